"""Structure from motion: SIFT features, matching and incremental mapping (pycolmap), followed
by our own bundle block adjustment (:mod:`engine.adjustment.bundle`) and optional georeferencing.

Stages of :func:`run_sfm`
-------------------------
1. **features** – ``pycolmap.extract_features`` (SIFT on the CPU).  Images are downscaled so
   that their larger side is at most ``SfMOptions.max_image_size``; COLMAP scales the keypoints
   back, so every coordinate in the database and in the reconstruction is in **full-resolution
   pixels** (and the camera has the full-resolution width, height, f, cx, cy).  With masks
   (``SfMOptions.masks``: the user's ``<photo>.mask.png`` files by default, or automatic masks)
   no feature is kept in the background: the masks are written as COLMAP mask PNGs
   (``<work>/masks/<image name>.png``, 0 = background) and given as
   ``ImageReaderOptions.mask_path``.  A folder listing leaves the mask files out.
2. **matching** – ``pycolmap.match_exhaustive`` or ``pycolmap.match_sequential`` with
   geometric verification (two-view geometry, RANSAC).
3. **mapping** – ``pycolmap.incremental_mapping``; the reconstruction with the most
   registered images is kept, the others are reported.
4. **conversion** – the COLMAP reconstruction becomes an engine :class:`~engine.project.Project`
   in memory, with the mapping of :mod:`engine.io.colmap_text` (photo frame = COLMAP camera
   frame with y and z reversed; ``OPENCV`` ≡ our Brown model with ``b1 = fx − fy``).
5. **bundle** – :func:`engine.adjustment.bundle.bundle_adjust` with ``datum="free"`` (default) and the
   self-calibration of ``SfMOptions.self_calibrate``.

Pixel convention
----------------
COLMAP's SIFT adds 0.5 to the VLFeat keypoint position, so a keypoint at the centre of the
top-left pixel has ``(0.5, 0.5)`` — exactly our convention (docs/conventions.md); keypoints,
principal points and image sizes copy unchanged.  Rescaling multiplies these corner-origin
coordinates by ``full size / scaled size``, which is exact for that convention.

Progress and cancellation
-------------------------
``SfMOptions.progress(fraction, message)`` is called at the start and end of every stage,
while the COLMAP stages run (they run in a worker thread and are polled), after every image
registered by the mapper and in every bundle iteration.  Returning ``False`` cancels: the COLMAP
stage is stopped through a ``pycolmap.CancellationToken``, :class:`engine.errors.Cancelled` is
raised, the temporary work folder is removed and nothing is written to ``output_dir``
(which is written atomically, only after success).
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..adjustment.bundle import BundleOptions, BundleResult, bundle_adjust
from ..errors import Cancelled
from ..errors import InputError, ParallelRaysError, TooFewPointsError
from ..geometry import guards
from ..geometry.intersection import intersect_batch
from ..io.exif import IMAGE_EXTENSIONS
from ..project import Image, ObjectPoint, Observation, Project
from ..geometry.rotation import opk_from_matrix
from ..geometry.transform3d import Transform3D, fit_similarity3d
from .options import CameraModel, Matcher, PrincipalPoint, SfMDatum, SfMOptions
from .recovery import pose_from_colmap

__all__ = ["SfMOptions", "Matcher", "CameraModel", "SfMDatum", "SfMResult", "run_sfm", "reconstruction_to_project", "GeoreferenceResult",
           "georeference", "IMAGE_EXTENSIONS", "drop_weak_tie_points", "principal_point_trial"]

#: file name endings treated as images when a folder is given
#: fraction of the total progress at the start of each stage
_STAGES = {"features": 0.0, "matching": 0.35, "mapping": 0.55, "bundle": 0.85, "done": 1.0}
_NEXT = {"features": "matching", "matching": "mapping", "mapping": "bundle", "bundle": "done"}


@dataclass
class SfMResult:
    """Result of :func:`run_sfm`.

    Attributes
    ----------
    project : Project
        Cameras (full-resolution pixels), oriented images (id = image name relative to the
        image folder, ``Image.file`` = the photo's absolute path), tie points and observations,
        after our bundle.
    bundle : BundleResult or None
    registered, unregistered : list of str
        Image ids oriented / not oriented (in the largest reconstruction, with the secondary
        models merged into it and the photos registered by resection, :mod:`engine.sfm.recovery`).
    stats : dict
        ``seconds`` per stage (``features``, ``matching``, ``mapping``, ``conversion``,
        ``bundle``, ``total``), ``n_images``, ``n_registered``, ``n_points``,
        ``n_observations``, ``mean_track_length``, ``colmap_mean_reprojection_error_px``,
        ``mean_reprojection_error_px`` (after our bundle, mean of |v| per observation),
        ``rms_reprojection_error_px``, ``n_reconstructions``, ``n_keypoints``,
        ``n_verified_pairs``, ``colmap_cameras`` (model and parameters from the mapper),
        ``recovery`` (``merged_models``, ``registered``, ``seconds``: :func:`engine.sfm.recovery.recover`),
        ``principal_point`` (the decision of ``SfMOptions.principal_point``).
    unregistered_reasons : dict
        ``{image id: "IMG_7: 23 matches to the model, 4 inliers after RANSAC (needs 12)"}``: why
        each photo left out could not be oriented.
    """

    project: Project
    bundle: BundleResult | None
    registered: list
    unregistered: list
    stats: dict
    unregistered_reasons: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary (the bundle result via its own ``to_dict``)."""
        return {"registered": list(self.registered), "unregistered": list(self.unregistered),
                "unregistered_reasons": dict(self.unregistered_reasons),
                "stats": self.stats, "project": self.project.summary(),
                "cameras": {k: c.to_dict() for k, c in self.project.cameras.items()},
                "bundle": None if self.bundle is None else self.bundle.to_dict()}


# ============================================================================ helpers
class _Reporter:
    """Maps stage-local fractions to the overall fraction and turns ``False`` into a cancel."""

    def __init__(self, callback):
        self.callback = callback
        self.cancelled = False

    def __call__(self, stage: str, local: float, message: str) -> bool:
        if self.callback is None:
            return True
        a, b = _STAGES[stage], _STAGES[_NEXT.get(stage, "done")]
        frac = a + (b - a) * min(max(float(local), 0.0), 1.0)
        if self.callback(frac, f"{stage}: {message}") is False:
            self.cancelled = True
            return False
        return True

    def check(self, stage: str, local: float, message: str) -> None:
        if not self(stage, local, message):
            raise Cancelled(f"cancelled during {stage}")


def _list_images(image_dir_or_paths) -> tuple[str, list[str]]:
    """Root folder and image names relative to it (posix separators, sorted); in a folder, the
    masks of its photos (:func:`engine.io.masks.is_mask_file`) are not images."""
    from ..io.masks import without_masks
    if isinstance(image_dir_or_paths, (str, os.PathLike)):
        root = os.path.abspath(os.fspath(image_dir_or_paths))
        if not os.path.isdir(root):
            raise InputError(root, None, "images", "is not a folder")
        names = []
        for dirpath, _dirs, files in os.walk(root):
            for fn in without_masks(fn for fn in files if fn.lower().endswith(IMAGE_EXTENSIONS)):
                rel = os.path.relpath(os.path.join(dirpath, fn), root)
                names.append(rel.replace(os.sep, "/"))
        names.sort()
    else:
        paths = [os.path.abspath(os.fspath(p)) for p in image_dir_or_paths]
        for p in paths:
            if not os.path.isfile(p):
                raise InputError(p, None, "image", "file not found")
        if not paths:
            raise InputError("<input>", None, "images", "no image given")
        root = os.path.commonpath([os.path.dirname(p) for p in paths])
        names = sorted(dict.fromkeys(os.path.relpath(p, root).replace(os.sep, "/") for p in paths))
    if len(names) < 2:
        raise InputError(root, None, "images", f"structure from motion needs at least 2 images, found {len(names)}")
    return root, names


def _same_device(root: str, names: list[str]) -> bool:
    """True when all images have the same pixel size and EXIF Make/Model (Pillow)."""
    from PIL import Image as PILImage

    keys = set()
    for n in names:
        try:
            with PILImage.open(os.path.join(root, n)) as im:
                ex = im.getexif()
                keys.add((im.size, ex.get(271), ex.get(272)))
        except OSError:
            return False
        if len(keys) > 1:
            return False
    return True


def _exif_prior_params(path: str, model: str):
    """COLMAP camera parameters from the engine's EXIF camera, or None when only a default."""
    try:
        from ..io.exif import read_exif, initial_camera
        cam, source = initial_camera(read_exif(path))
    except Exception:  # unreadable EXIF: let COLMAP decide
        return None
    if source == "default":
        return None
    f, cx, cy = cam.f, cam.cx, cam.cy
    params = {"SIMPLE_PINHOLE": [f, cx, cy], "PINHOLE": [f, f, cx, cy], "SIMPLE_RADIAL": [f, cx, cy, 0.0],
              "RADIAL": [f, cx, cy, 0.0, 0.0], "OPENCV": [f, f, cx, cy, 0.0, 0.0, 0.0, 0.0]}.get(model)
    return None if params is None else (params, f, source)


def _write_masks(opt: SfMOptions, root: str, names: list[str], work: str, report=None) -> tuple[str | None, dict]:
    """The COLMAP mask folder of the photos (``<work>/masks``), or None when no photo has a mask.

    Each photo gets ``<work>/masks/<image name>.png`` (8-bit, 0 = background) once one photo has
    a mask: COLMAP drops a photo whose mask file is missing ("MASK_ERROR"), so a photo without
    a mask gets an all-object one.

    Returns
    -------
    folder : str or None
    stats : dict
        ``{"mode", "files", "auto", "object_fraction": {image name: share of object pixels}}``.
    """
    from ..io.masks import find_mask, photo_shape, read_mask, write_mask
    st: dict = {"mode": str(opt.masks), "files": 0, "auto": 0, "object_fraction": {}}
    if opt.masks == "none":
        return None, st
    folder = os.path.join(work, "masks")
    unmasked = []
    for i, n in enumerate(names):
        if report is not None:
            report.check("features", 0.0, f"masks {i + 1}/{len(names)}")
        photo = os.path.join(root, *n.split("/"))
        found = find_mask(photo)
        if found is None and opt.masks != "auto":
            unmasked.append((n, photo))
            continue
        if found is not None:
            m = read_mask(found, shape=photo_shape(photo))
            st["files"] += 1
        else:
            m = np.asarray(opt.auto_masker(photo), dtype=bool)
            if m.shape != photo_shape(photo):
                raise InputError(photo, None, "size", f"automatic mask of shape {m.shape}, the photo is "
                                                      f"{photo_shape(photo)} (H, W)")
            st["auto"] += 1
        write_mask(os.path.join(folder, *n.split("/")) + ".png", m)
        st["object_fraction"][n] = float(m.mean())
    if not st["files"] + st["auto"]:
        return None, st
    for n, photo in unmasked:
        write_mask(os.path.join(folder, *n.split("/")) + ".png", np.ones(photo_shape(photo), dtype=bool))
    return folder, st


def _elapsed_poll(t0: float, tau: float, what: str):
    """Poll function for a COLMAP stage without progress reports: an estimated fraction
    ``t / (t + tau)`` (monotonic, < 1) and the elapsed time.  The COLMAP database is never
    read while a stage writes it (a concurrent reader makes COLMAP abort with
    "database is locked")."""
    def poll():
        t = time.perf_counter() - t0
        return t / (t + tau), f"{what}, {t:.0f} s"
    return poll


def _run_polled(fn, token, report: _Reporter, stage: str, poll=None, interval: float = 0.25):
    """Run ``fn()`` in a worker thread; poll ``report`` (and ``poll() -> (fraction, msg)``) meanwhile.

    A ``False`` from the callback cancels ``token`` and raises :class:`Cancelled` once the
    worker has stopped; an exception of ``fn`` is re-raised.
    """
    out: dict = {}

    def work():
        try:
            out["value"] = fn()
        except BaseException as exc:  # re-raised in the caller's thread
            out["error"] = exc

    th = threading.Thread(target=work, name=f"pglab-sfm-{stage}", daemon=True)
    th.start()
    while th.is_alive():
        th.join(interval)
        if not th.is_alive():
            break
        frac, msg = poll() if poll is not None else (0.0, "running")
        if not report(stage, frac, msg):
            token.cancel()
            th.join()
            raise Cancelled(f"cancelled during {stage}")
    if report.cancelled:
        raise Cancelled(f"cancelled during {stage}")
    if "error" in out:
        raise out["error"]
    return out.get("value")


# ============================================================================ conversion
def reconstruction_to_project(rec, *, image_ids: dict | None = None, return_info: bool = False):
    """Convert a ``pycolmap.Reconstruction`` into an engine :class:`~engine.project.Project`.

    Parameters
    ----------
    rec : pycolmap.Reconstruction
    image_ids : dict, optional
        ``{COLMAP image name: engine image id}``; default the name itself.
    return_info : bool
        Also return ``{"duplicate_observations_dropped": n}``.

    Returns
    -------
    project : Project
        Cameras ``"<camera_id>"`` (model mapping of :mod:`engine.io.colmap_text`), the images
        with a pose (``R = R_cwᵀ F``, ``X0 = −R_cwᵀ t``, ``F = diag(1, −1, −1)``), tie points
        ``"<point3D_id>"`` and one observation per 2D point with a 3D point (pixel coordinates
        unchanged: both use the corner origin with the top-left pixel centre at (0.5, 0.5)).
        When COLMAP ties two keypoints of one image to the same 3D point, only the one closer
        to the projection is kept (the project format has one observation per image and point).
    info : dict, only with ``return_info``
    """
    from ..io.colmap_text import COLMAP_MODELS, _camera_from_colmap

    prj = Project()
    dropped = 0
    for cid, cam in rec.cameras.items():
        model = cam.model.name
        if model not in COLMAP_MODELS:
            raise InputError("<reconstruction>", None, "camera model",
                             f"camera {cid}: model {model} cannot be represented by the engine")
        prj.cameras[str(cid)] = _camera_from_colmap("<reconstruction>", None, str(cid), model, int(cam.width),
                                                    int(cam.height), [float(v) for v in cam.params])
    used = set()
    for iid in sorted(rec.images):
        im = rec.images[iid]
        if not im.has_pose:
            continue
        name = im.name if image_ids is None else image_ids.get(im.name, im.name)
        R, X0 = pose_from_colmap(im.cam_from_world())
        prj.images[name] = Image(name, str(im.camera_id), file=im.name, X0=X0, opk=np.array(opk_from_matrix(R)))
        seen: dict[int, int] = {}  # point3D id → index in prj.observations
        for p2 in im.points2D:
            if p2.has_point3D():
                pid = int(p2.point3D_id)
                uv = np.array(p2.xy, dtype=float)
                if pid in seen:
                    # COLMAP may attach two keypoints of one image (e.g. the same location with
                    # two SIFT orientations) to one 3D point; the project format allows one
                    # observation per (image, point): keep the one that reprojects better
                    dropped += 1
                    proj = im.project_point(rec.points3D[pid].xyz)
                    if proj is not None:
                        k = seen[pid]
                        if np.linalg.norm(uv - proj) < np.linalg.norm(prj.observations[k].uv - proj):
                            prj.observations[k].uv = uv
                    continue
                used.add(pid)
                seen[pid] = len(prj.observations)
                prj.observations.append(Observation(name, str(pid), uv))
    for pid in sorted(rec.points3D):
        if pid in used:
            prj.points[str(pid)] = ObjectPoint(str(pid), np.array(rec.points3D[pid].xyz, dtype=float), role="tie")
    if return_info:
        return prj, {"duplicate_observations_dropped": dropped}
    return prj


def drop_weak_tie_points(project: Project, min_angle_deg: float = 0.5) -> list[str]:
    """Remove tie points (and their observations) whose rays are nearly parallel.

    The spread of a point's rays is measured as twice the largest angle between a ray
    (projection centre → point) and the mean ray direction, which lies between the largest
    pairwise intersection angle and twice it.  Tie points with a spread below ``min_angle_deg``
    or seen in fewer than 2 oriented images are removed (control/check points are kept).
    Returns the removed ids.
    """
    ids, dirs, pidx = [], [], []
    index = {}
    for o in project.observations:
        p = project.points.get(o.point)
        im = project.images.get(o.image)
        if p is None or p.role != "tie" or p.XYZ is None or im is None or not im.oriented:
            continue
        k = index.setdefault(o.point, len(index))
        d = np.asarray(p.XYZ, float) - np.asarray(im.X0, float)
        dirs.append(d)
        pidx.append(k)
    if not index:
        return []
    ids = list(index)
    D = np.array(dirs)
    D /= np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-300)
    k = np.array(pidx)
    P = len(ids)
    m = np.zeros((P, 3))
    np.add.at(m, k, D)
    cnt = np.bincount(k, minlength=P)
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)
    ang = np.arccos(np.clip(np.sum(D * m[k], axis=1), -1.0, 1.0))
    spread = np.zeros(P)
    np.maximum.at(spread, k, ang)
    weak = (2.0 * spread < np.radians(min_angle_deg)) | (cnt < 2)
    drop = {ids[i] for i in np.nonzero(weak)[0]}
    _remove_points(project, drop)
    return sorted(drop)


def _remove_points(project: Project, ids) -> None:
    """Delete points ``ids`` and their observations from ``project``."""
    ids = set(ids)
    if ids:
        project.observations = [o for o in project.observations if o.point not in ids]
        for pid in ids:
            del project.points[pid]


def _reprojection_errors(project: Project) -> np.ndarray:
    """|projected − observed| (px) of every observation of an oriented image with a known point."""
    out = []
    by_img: dict = {}
    for o in project.observations:
        p = project.points.get(o.point)
        img = project.images.get(o.image)
        if p is None or p.XYZ is None or img is None or not img.oriented or p.role == "check":
            continue
        by_img.setdefault(o.image, []).append((o.uv, p.XYZ))
    for iid, rows in by_img.items():
        img = project.images[iid]
        cam = project.cameras[img.camera]
        uv = np.array([r[0] for r in rows])
        X = np.array([r[1] for r in rows])
        c = (X - img.X0) @ img.R()  # photo-frame coordinates Rᵀ (X − X0)
        xy = np.column_stack([-cam.f * c[:, 0] / c[:, 2], -cam.f * c[:, 1] / c[:, 2]])
        out.append(np.linalg.norm(cam.photo_to_pixel_distorted(xy) - uv, axis=1))
    return np.concatenate(out) if out else np.zeros(0)


# ============================================================================ the pipeline
def _colmap_options(cls, **values):
    """A pycolmap options object ``cls()`` with the given values set; ``a__b=v`` sets the
    nested ``options.a.b = v``."""
    o = cls()
    for key, v in values.items():
        *path, last = key.split("__")
        target = o
        for name in path:
            target = getattr(target, name)
        setattr(target, last, v)
    return o


def run_sfm(image_dir_or_paths, options: SfMOptions | None = None) -> SfMResult:
    """Orient a set of photos by structure from motion, then adjust them with our bundle.

    Parameters
    ----------
    image_dir_or_paths : str, os.PathLike or sequence of paths
        A folder (searched recursively for :data:`IMAGE_EXTENSIONS`) or a list of image files.
    options : SfMOptions, optional

    Returns
    -------
    SfMResult

    Raises
    ------
    InputError
        Missing folder / files, fewer than 2 images, unknown option values.
    TooFewPointsError
        No reconstruction could be built (too few matches).
    engine.errors.Cancelled
        The progress callback returned ``False``; nothing is written to ``output_dir``.
    """
    import pycolmap

    opt = (options or SfMOptions()).validate()
    report = _Reporter(opt.progress)
    t_start = time.perf_counter()
    report.check("features", 0.0, "listing images")
    root, names = _list_images(image_dir_or_paths)
    single = _same_device(root, names) if opt.single_camera is None else bool(opt.single_camera)

    own_dir = opt.work_dir is None
    work = tempfile.mkdtemp(prefix="pglab_sfm_") if own_dir else os.path.abspath(opt.work_dir)
    os.makedirs(work, exist_ok=True)
    db = os.path.join(work, "database.db")
    if os.path.exists(db):
        raise InputError(db, None, "work_dir", "already holds a COLMAP database; use an empty folder")
    stats: dict = {"seconds": {}, "n_images": len(names), "single_camera": single,
                   "max_image_size": opt.max_image_size}
    try:
        # ------------------------------------------------------------ 1. features
        t0 = time.perf_counter()
        token = pycolmap.CancellationToken()
        eo = _colmap_options(pycolmap.FeatureExtractionOptions, max_image_size=int(opt.max_image_size),
                             num_threads=int(opt.num_threads), sift__max_num_features=int(opt.max_num_features))
        ro = pycolmap.ImageReaderOptions()
        ro.camera_model = str(opt.camera_model)
        mask_dir, stats["masks"] = _write_masks(opt, root, names, work, report)
        if mask_dir is not None:
            ro.mask_path = mask_dir
        mode = pycolmap.CameraMode.SINGLE if single else pycolmap.CameraMode.PER_IMAGE
        if single:
            prior = _exif_prior_params(os.path.join(root, names[0]), str(opt.camera_model))
            if prior is not None:
                # our EXIF reader knows more cameras (sensor table, 35 mm equivalent) than COLMAP's
                # default (1.2 × the larger side); a good prior matters for the initial pair
                ro.camera_params = ",".join(f"{v:.6f}" for v in prior[0])
                stats["focal_prior"] = {"f_px": prior[1], "source": prior[2]}
        n_img = len(names)
        _run_polled(lambda: pycolmap.extract_features(db, root, image_names=names, camera_mode=mode, reader_options=ro,
                                                      extraction_options=eo, device=pycolmap.Device.cpu,
                                                      cancellation_token=token),
                    token, report, "features",
                    poll=_elapsed_poll(t0, 1.5 * n_img, f"SIFT on {n_img} images"))
        stats["seconds"]["features"] = time.perf_counter() - t0
        dbo = pycolmap.Database.open(db)
        try:
            stats["n_keypoints"] = {im.name: int(dbo.num_keypoints_for_image(im.image_id)) for im in dbo.read_all_images()}
        except Exception:  # statistics only
            stats["n_keypoints"] = None
        finally:
            dbo.close()
        report.check("features", 1.0, f"{len(names)} images, {stats['seconds']['features']:.1f} s")

        # ------------------------------------------------------------ 2. matching
        t0 = time.perf_counter()
        token = pycolmap.CancellationToken()
        mo = pycolmap.FeatureMatchingOptions()
        mo.num_threads = int(opt.num_threads)
        vo = pycolmap.TwoViewGeometryOptions()
        vo.ransac.random_seed = int(opt.seed)
        n_pairs = n_img * (n_img - 1) // 2
        if opt.matcher == "exhaustive":
            fn = lambda: pycolmap.match_exhaustive(db, matching_options=mo, verification_options=vo,
                                                  device=pycolmap.Device.cpu, cancellation_token=token)
        else:
            po = pycolmap.SequentialPairingOptions()
            po.overlap = int(opt.sequential_overlap)
            po.quadratic_overlap = False
            po.num_threads = int(opt.num_threads)
            n_pairs = sum(min(opt.sequential_overlap, n_img - 1 - i) for i in range(n_img))
            fn = lambda: pycolmap.match_sequential(db, matching_options=mo, pairing_options=po, verification_options=vo,
                                                  device=pycolmap.Device.cpu, cancellation_token=token)
        _run_polled(fn, token, report, "matching",
                    poll=_elapsed_poll(t0, 0.15 * n_pairs, f"matching {n_pairs} pairs"))
        stats["seconds"]["matching"] = time.perf_counter() - t0
        dbo = pycolmap.Database.open(db)
        try:
            stats["n_verified_pairs"] = int(dbo.num_verified_image_pairs())
        finally:
            dbo.close()
        report.check("matching", 1.0, f"{stats['n_verified_pairs']} verified pairs, "
                     f"{stats['seconds']['matching']:.1f} s")

        # ------------------------------------------------------------ 3. mapping
        t0 = time.perf_counter()
        token = pycolmap.CancellationToken()
        mp = _colmap_options(pycolmap.IncrementalPipelineOptions, num_threads=int(opt.num_threads),
                             random_seed=int(opt.seed), mapper__random_seed=int(opt.seed),
                             triangulation__random_seed=int(opt.seed), extract_colors=False)
        if opt.recover:
            mp.min_model_size = 2  # keep COLMAP's small secondary models: recovery merges them
        model_dir = os.path.join(work, "sparse")
        os.makedirs(model_dir, exist_ok=True)
        n_reg = [0]

        def next_image():
            n_reg[0] += 1
            if not report("mapping", n_reg[0] / n_img, f"registering image {n_reg[0]}"):
                token.cancel()

        def map_once(seed):
            mp.random_seed = mp.mapper.random_seed = mp.triangulation.random_seed = int(seed)  # −1: unseeded
            n_reg[0] = 0
            out_dir = os.path.join(model_dir, f"seed{seed}")
            os.makedirs(out_dir, exist_ok=True)
            return _run_polled(lambda: pycolmap.incremental_mapping(db, root, out_dir, mp, next_image_callback=next_image,
                                                                    cancellation_token=token),
                               token, report, "mapping", poll=lambda: (n_reg[0] / n_img, f"{n_reg[0]} images registered"))

        # the incremental mapper depends on its choice of the initial pair: when the best model
        # holds less than half of the images, retry — unseeded (COLMAP's deterministic seeded mode
        # was measured to fail on OpenSfM's Lund sequence, 2/29, where the unseeded run orients 29/29)
        # — and keep the largest model
        recs, tries = {}, []
        for attempt in range(opt.mapping_attempts):
            got = map_once(int(opt.seed) if attempt == 0 else -1)
            if report.cancelled:
                break
            size = max((r.num_reg_images() for r in got.values()), default=0)
            tries.append(int(size))
            if got and size > max((r.num_reg_images() for r in recs.values()), default=0):
                recs = got
            if size >= 0.5 * n_img:
                break
        stats["mapping_attempts"] = tries
        stats["seconds"]["mapping"] = time.perf_counter() - t0
        if report.cancelled:
            raise Cancelled("cancelled during mapping")
        if not recs:
            raise TooFewPointsError("incremental mapping found no reconstruction (too few matches between the images)")
        best = max(recs.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
        stats["n_reconstructions"] = len(recs)
        stats["reconstruction_sizes"] = sorted((int(r.num_reg_images()) for r in recs.values()), reverse=True)
        stats["colmap_mean_reprojection_error_px"] = float(best.compute_mean_reprojection_error())
        stats["colmap_cameras"] = {str(k): {"model": c.model.name, "params": [float(v) for v in c.params]}
                                   for k, c in best.cameras.items()}
        report.check("mapping", 1.0, f"{best.num_reg_images()}/{n_img} images, {best.num_points3D()} points, "
                     f"{stats['seconds']['mapping']:.1f} s")

        # ------------------------------------------------------------ 4. conversion (+ recovery)
        t0 = time.perf_counter()
        reasons = {}
        if opt.recover:
            # merge COLMAP's secondary models, then resect every photo still left out (recovery.py)
            from .recovery import recover
            model, rinfo = recover(recs, db, names, min_inliers=opt.recover_min_inliers,
                                   max_error_px=opt.recover_max_error_px, seed=opt.seed)
            project, info = model.project, model.info
            reasons = rinfo.pop("reasons")
            stats["recovery"] = rinfo
        else:
            project, info = reconstruction_to_project(best, return_info=True)
        stats.update(info)
        stats["seconds"]["conversion"] = time.perf_counter() - t0
        registered = list(project.images)
        unregistered = [n for n in names if n not in project.images]
        for n in unregistered:
            reasons.setdefault(n, f"{n}: not registered by the mapper" + ("" if opt.recover else " (recovery off)"))
        # images COLMAP read but could not orient stay in the project (camera known, no EO)
        name_cam = {}
        for rec in recs.values():
            for im in rec.images.values():
                name_cam.setdefault(im.name, str(im.camera_id))
        for n in unregistered:
            if n in name_cam and name_cam[n] in project.cameras:
                project.images[n] = Image(n, name_cam[n], file=n)
        for im in project.images.values():  # Image.file: the photo's own (absolute) path
            im.file = os.path.join(root, *im.file.split("/"))

        # ------------------------------------------------------------ 5. bundle
        t0 = time.perf_counter()
        bres = None
        stats["weak_points_dropped"] = len(drop_weak_tie_points(project, opt.min_ray_angle_deg))
        if opt.run_bundle:
            trial = opt.principal_point == PrincipalPoint.AUTO and not {"cx", "cy"} <= set(opt.self_calibrate)
            calib = tuple(opt.self_calibrate)
            if opt.principal_point == PrincipalPoint.ESTIMATE:
                calib += tuple(k for k in ("cx", "cy") if k not in calib)
            span = 0.5 if trial else 1.0  # the trial bundle reports the second half

            def bprog(frac, msg):
                return report("bundle", span * frac, msg)

            def bopts(names, progress):
                return BundleOptions(self_calibrate=names, datum=str(opt.datum), image_sigma_px=opt.image_sigma_px,
                                     robust=opt.robust, progress=progress)

            oriented = {k: v for k, v in project.images.items() if v.oriented}
            for attempt in range(3):
                sub = Project(cameras=project.cameras, images=oriented, points=project.points,
                              observations=project.observations)
                try:
                    bres = bundle_adjust(sub, bopts(calib, bprog))
                    break
                except ParallelRaysError as e:
                    # tie points the adjustment drove to (nearly) parallel rays (distorted models):
                    # drop them and adjust again; control/check points are never dropped
                    drop = {i for i in getattr(e, "point_ids", ()) if project.points.get(i) is not None
                            and project.points[i].role == "tie"}
                    if not drop or attempt == 2:
                        raise
                    _remove_points(project, drop)
                    stats["weak_points_dropped"] += len(drop)
            stats["principal_point"] = {"mode": str(opt.principal_point), "estimated": "cx" in calib}
            if trial:
                bres = principal_point_trial(sub, bres, calib, bopts, lambda f, m: report("bundle", 0.5 + 0.5 * f, m),
                                              stats["principal_point"])
            project.cameras = sub.cameras
        stats["seconds"]["bundle"] = time.perf_counter() - t0
        err = _reprojection_errors(project)
        stats.update({
            "n_registered": len(registered), "n_points": len(project.points),
            "n_observations": len(project.observations),
            "mean_track_length": len(project.observations) / max(len(project.points), 1),
            "mean_reprojection_error_px": float(err.mean()) if err.size else None,
            "rms_reprojection_error_px": float(np.sqrt(np.mean(err ** 2))) if err.size else None,
        })
        stats["seconds"]["total"] = time.perf_counter() - t_start
        report.check("bundle", 1.0, f"σ0 = {bres.sigma0:.3g}" if bres is not None and bres.sigma0 else "done")
        result = SfMResult(project, bres, registered, unregistered, stats,
                           {n: reasons[n] for n in unregistered if n in reasons})
        if opt.output_dir is not None:
            from ..io.project_csv import write_project

            write_project(project, opt.output_dir)
        return result
    finally:
        if own_dir:
            shutil.rmtree(work, ignore_errors=True)


def principal_point_trial(sub: Project, bres: BundleResult, calib: tuple, bopts, progress, record: dict):
    """``principal_point="auto"``: adjust a copy of ``sub`` with cx, cy added to ``calib``; keep it
    (copied into ``sub``, its result returned) when the block determines them.

    Determined means, for every camera: σ(cx), σ(cy) ≤ ``PP_SIGMA_REL`` × the larger image side,
    and no correlation warning of the trial (:mod:`engine.adjustment.bundle.diagnostics`:
    |ρ| > ``PP_MAX_CORRELATION`` with another calibration parameter, or block-wide with the
    exterior orientations) involves cx or cy.  ``record`` gets ``estimated``, ``cameras``
    (``{id: {cx, cy, sigma_cx, sigma_cy, limit_px}}`` of the trial) and ``reason``.
    """
    import copy

    from ..errors import PglabError
    from .options import PP_MAX_CORRELATION, PP_SIGMA_REL

    trial = copy.deepcopy(sub)
    names = calib + tuple(k for k in ("cx", "cy") if k not in calib)
    try:
        tres = bundle_adjust(trial, bopts(names, progress))
    except Cancelled:
        raise
    except PglabError as e:
        record.update(estimated=False, reason=f"the trial adjustment with cx, cy failed: {e}")
        bres.warnings.append(f"principal point held at the image centre: {record['reason']}")
        return bres
    why = []
    cams = {}
    for cid, c in tres.cameras.items():
        std = c.get("std") or {}
        lim = PP_SIGMA_REL * max(sub.cameras[cid].width, sub.cameras[cid].height)
        cams[cid] = {"cx": c["cx"], "cy": c["cy"], "sigma_cx": std.get("cx"), "sigma_cy": std.get("cy"),
                     "limit_px": lim}
        for k in ("cx", "cy"):
            s = std.get(k)
            if s is None or not s <= lim:
                why.append(f"camera {cid}: σ({k}) = {s if s is None else round(s, 2)} px > {lim:.2f} px")
    for w in tres.parameter_warnings:
        if w["kind"] == "correlation" and abs(w["correlation"]) > PP_MAX_CORRELATION and any(
                p.endswith(": cx") or p.endswith(": cy") for p in w["parameters"]):
            why.append(w["message"])
    record.update(cameras=cams, estimated=not why, reason="; ".join(why) if why else
                  "σ(cx), σ(cy) within the limit and no correlation above the limit")
    if why:
        bres.warnings.append("principal point held at the image centre (the block does not determine it): "
                             + "; ".join(why[:3]))
        return bres
    sub.cameras.update(trial.cameras)
    for k, im in trial.images.items():
        sub.images[k].X0, sub.images[k].opk = im.X0, im.opk
    for k, p in trial.points.items():
        if k in sub.points:
            sub.points[k].XYZ = p.XYZ
    return tres


# ============================================================================ georeference
@dataclass
class GeoreferenceResult:
    """Result of :func:`georeference`.

    Attributes
    ----------
    project : Project
        The georeferenced project (the input, modified in place).
    similarity : Transform3D
        7-parameter similarity SfM frame → control frame fitted to the intersected control.
    sfm_coordinates : dict
        ``{point id: (3,)}`` control / check points intersected in the SfM frame.
    similarity_check : dict
        Check-point differences after the similarity only: ``residuals`` ``{id: (3,)}``
        (transformed − surveyed) and ``rmse`` [X, Y, Z] (None without check points).
    bundle : BundleResult or None
        Bundle with the control as weighted observations (datum ``"control"``); its
        ``check`` / ``check_rmse`` hold the check-point differences after the bundle.
    """

    project: Project
    similarity: Transform3D
    sfm_coordinates: dict
    similarity_check: dict
    bundle: BundleResult | None

    def to_dict(self) -> dict:
        return {"similarity": self.similarity.to_dict(),
                "sfm_coordinates": {k: [float(a) for a in v] for k, v in self.sfm_coordinates.items()},
                "similarity_check": {"residuals": {k: [float(a) for a in v] for k, v in
                                                   self.similarity_check["residuals"].items()},
                                     "rmse": self.similarity_check["rmse"]},
                "bundle": None if self.bundle is None else self.bundle.to_dict()}


def _rmse3(res: dict):
    if not res:
        return None
    a = np.array(list(res.values()))
    return [float(v) for v in np.sqrt(np.mean(a ** 2, axis=0))]


def georeference(project: Project, control_points: dict, observations, check_ids=(), *, sigma=0.01,
                 self_calibrate=(), image_sigma_px: float = 1.0, run_bundle: bool = True,
                 bundle_options: BundleOptions | None = None, progress=None) -> GeoreferenceResult:
    """Bring an SfM project into the frame of surveyed control points.

    1. every control / check point measured in ≥ 2 oriented images is intersected in the SfM
       frame (:func:`engine.geometry.intersection.intersect_batch`, pixels corrected for distortion);
    2. the 7-parameter similarity SfM → control is fitted to the control points (not the check
       points) by :func:`engine.geometry.transform3d.fit_similarity3d`, weighted by 1/σ²;
    3. all projection centres, attitudes and points are transformed (``X0' = T(X0)``,
       ``R' = R_T R``, ``X' = T(X)``);
    4. the control (role ``"control"``, σ = ``sigma``) and check points (role ``"check"``) and
       their image observations are added and :func:`engine.adjustment.bundle.bundle_adjust` is run with
       ``datum="control"``; the check points are reported separately (after the similarity
       and after the bundle).

    Parameters
    ----------
    project : Project
        Oriented SfM project (e.g. ``run_sfm(...).project``); modified in place.
    control_points : dict
        ``{point id: (X, Y, Z)}`` surveyed coordinates of control *and* check points (metres).
    observations : iterable of (image id, point id, u, v) or (image id, point id, u, v, σ)
        Pixel measurements of these points (our pixel convention); σ (px, scalar, (2,) or
        None) is kept on the observation for the bundle (None: ``image_sigma_px``).
    check_ids : iterable of str
        Points of ``control_points`` used as check points only.
    sigma : float, (3,) or dict
        σ of the control coordinates in metres (one value, per axis, or ``{id: σ or (3,)}``).
    self_calibrate : tuple of str
        IO parameters to estimate in the georeferenced bundle.
    image_sigma_px : float
        σ of the image measurements (tie points and GCP measurements), px.
    run_bundle : bool
        False: stop after the similarity.
    bundle_options : BundleOptions, optional
        The bundle's options (robust loss, data snooping, …); its ``datum`` becomes
        ``"control"``; ``self_calibrate`` and ``image_sigma_px`` are then taken from it, not from
        the arguments of the same name.
    progress : callable or None
        ``progress(fraction, message) -> bool`` forwarded to the bundle (False = cancel).

    Returns
    -------
    GeoreferenceResult

    Raises
    ------
    InputError
        A point id that clashes with a tie point, an unknown image, a check id without
        coordinates.
    TooFewPointsError
        Fewer than 3 control points could be intersected.
    """
    check = {str(c) for c in check_ids}
    ctrl = {str(k): np.asarray(v, dtype=float).reshape(3) for k, v in control_points.items()}
    for k, X in ctrl.items():
        guards.check_coordinates(X[None], "control point", [k])
    for c in check:
        if c not in ctrl:
            raise InputError("<input>", None, "check_ids", f"check point {c!r} has no coordinates")
    for k in ctrl:
        if k in project.points and project.points[k].role == "tie":
            raise InputError("<input>", None, "point", f"control point id {k!r} is also a tie point id; rename it")
    if bundle_options is not None:
        self_calibrate, image_sigma_px = bundle_options.self_calibrate, bundle_options.image_sigma_px
    obs, obs_sigma = [], {}
    for row in observations:
        img, pid, u, v = row[:4]
        img, pid = str(img), str(pid)
        if img not in project.images:
            raise InputError("<input>", None, "image", f"unknown image {img!r} in a control observation")
        if pid not in ctrl:
            continue
        obs.append((img, pid, float(u), float(v)))
        if len(row) > 4 and row[4] is not None:
            obs_sigma[len(obs) - 1] = np.broadcast_to(np.asarray(row[4], dtype=float), (2,)).copy()
    # ---------------------------------------------------------------- 1. intersection (SfM frame)
    ids = [k for k in ctrl if any(o[1] == k and project.images[o[0]].oriented for o in obs)]
    index = {k: n for n, k in enumerate(ids)}
    rows = [o for o in obs if o[1] in index and project.images[o[0]].oriented]
    pidx, xy, Rs, X0s, fs = [], [], [], [], []
    for img, pid, u, v in rows:
        im = project.images[img]
        cam = guards.check_camera(project.cameras[im.camera])
        guards.check_pixels(cam, [[u, v]], "control observation", [f"image {img}, point {pid}"])
        pidx.append(index[pid])
        xy.append(cam.pixel_to_photo_corrected(np.array([[u, v]]))[0])
        Rs.append(im.R())
        X0s.append(im.X0)
        fs.append(cam.f)
    sfm_xyz = {}
    if rows:
        bi = intersect_batch(np.array(pidx), np.array(xy), np.array(Rs), np.array(X0s), np.array(fs), n_points=len(ids),
                             sigma=image_sigma_px)
        sfm_xyz = {k: bi.XYZ[n].copy() for k, n in index.items() if bi.ok[n]}
    ctl_ids = [k for k in sfm_xyz if k not in check]
    if len(ctl_ids) < 3:
        raise TooFewPointsError(f"georeferencing needs ≥ 3 control points seen in ≥ 2 oriented images; "
                                f"got {len(ctl_ids)} ({', '.join(ctl_ids) or 'none'})")

    def sig_of(k):
        s = sigma.get(k, 0.01) if isinstance(sigma, dict) else sigma
        return np.broadcast_to(np.asarray(s, dtype=float), (3,)).copy()

    # ---------------------------------------------------------------- 2. similarity
    for k in ctl_ids:
        guards.check_sigma(sig_of(k)[None], "control point", [k], allow_zero=True)
    src = np.array([sfm_xyz[k] for k in ctl_ids])
    dst = np.array([ctrl[k] for k in ctl_ids])
    w = np.array([1.0 / np.maximum(sig_of(k), 1e-9) ** 2 for k in ctl_ids])
    T = fit_similarity3d(src, dst, w / w.max())
    # ---------------------------------------------------------------- 3. transform the block
    RT = T.rotation
    for im in project.images.values():
        if im.oriented:
            R = RT @ im.R()
            im.X0 = T.apply(im.X0)
            im.opk = np.array(opk_from_matrix(R))
    for p in project.points.values():
        if p.XYZ is not None:
            p.XYZ = T.apply(p.XYZ)
        if p.XYZ_approx is not None:
            p.XYZ_approx = T.apply(p.XYZ_approx)
    sim_check = {k: T.apply(sfm_xyz[k]) - ctrl[k] for k in sfm_xyz if k in check}
    # ---------------------------------------------------------------- 4. add control, bundle
    for k, XYZ in ctrl.items():
        if k in check:
            project.points[k] = ObjectPoint(k, XYZ.copy(), role="check")
        else:
            project.points[k] = ObjectPoint(k, XYZ.copy(), sigma=sig_of(k), role="control")
    project.observations = [o for o in project.observations if o.point not in ctrl]
    for n, (img, pid, u, v) in enumerate(obs):
        project.observations.append(Observation(img, pid, np.array([u, v]), obs_sigma.get(n)))
    bres = None
    if run_bundle:
        oriented = {k: v for k, v in project.images.items() if v.oriented}
        sub = Project(cameras=project.cameras, images=oriented, points=project.points,
                      observations=[o for o in project.observations if o.image in oriented])
        if bundle_options is None:
            bopt = BundleOptions(self_calibrate=tuple(self_calibrate), datum="control",
                                 image_sigma_px=image_sigma_px, progress=progress)
        else:
            bopt = dataclasses.replace(bundle_options, datum="control",
                                       progress=progress if progress is not None else bundle_options.progress)
        bres = bundle_adjust(sub, bopt)
        project.cameras = sub.cameras
    return GeoreferenceResult(project, T, sfm_xyz, {"residuals": sim_check, "rmse": _rmse3(sim_check)}, bres)
