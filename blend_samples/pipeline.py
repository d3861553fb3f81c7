"""The main job: photos + control → oriented cameras, textured mesh, orthophoto, report, .blend.

``python blend_samples/pipeline.py [--data DIR] [--out out/sample]`` (``make sample``).
``DIR`` (default: the embedded sample ``blend_samples/relief_sample``, docs/sample.md) holds the
photos (``DIR/images/`` or ``DIR`` itself) and optionally

* control: ``gcp_list.txt`` (ODM: coordinates + image measurements) and/or ``points.csv``
  (engine format: coordinates, σ, role control/check) + ``observations_approx.csv`` /
  ``observations.csv`` (image measurements, engine pixels);
* ``truth.json`` (the generator's truth: camera poses, IO, targets) → accuracy against it;
* ``dataset.json`` (pipeline hints: ``ortho_plane_points``, ``render_planes``,
  ``object_size_m``, ``ortho_gsd_m``, ``target_diameter_m``, ``sfm_max_image_size``,
  ``sfm_max_num_features``; ``surface``: the dataset's own surface settings, names of
  :data:`engine.workflows.surface.SETTINGS` and optionally a ``profile``, used unless
  ``--profile`` is given — see :func:`surface_options`).

Without control (e.g. the Sceaux castle photos in ``/work/shared/data/sceaux_castle``) the
result stays in the free SfM frame (arbitrary scale) and the summary says so.

Stages (each timed, logged, and recorded in ``OUT/pipeline.json`` as ``ok``, ``skipped (why)``
or ``failed: …``; ``blend`` is skipped where Blender's ``bpy`` module is not installed):

1. ``sfm`` — SIFT + matching + incremental mapping (pycolmap) + our bundle
   (engine.workflows.orient.orient_photos, free frame);
2. ``targets`` — approximate georeference (similarity to the control from the approximate
   measurements: the workflow's ``georeference`` method without bundle), prediction of every target in the
   photos where it was measured (engine.measurement.measure.predict_point) and refinement by the circular
   target-centre operator (engine.measurement.matching.circular_target_center, seed 1383-1386: centroid,
   then ellipse fit to the edge points), radius range from the predicted depth;
3. ``georeference`` — similarity to the control with the refined measurements, then the bundle
   with the control as weighted observations and self-calibration of f, cx, cy, k1, k2, p1, p2
   (the workflow's ``georeference`` method: engine.adjustment.bundle.bundle_adjust, datum
   "control", seed 930-963); check points intersected;
4. ``dense`` → ``mesh`` (Poisson) → ``uv`` → ``texture``: the stage functions of the one surface
   chain, engine.workflows.surface (dense_stage, mesh_stage, uv_stage, texture_stage), with the
   photos of engine.workflows.photos.Photos;
5. ``ortho`` — orthophoto on the relief plane (the mosaic of engine.workflows.ortho.orthophotos on an
   OrthoPlane with the relief of the dense cloud in the plane frame, true ortho), GeoTIFF + world
   file + PNG;
6. ``export`` — OBJ / GLB (texture) / PLY and the dense cloud PLY (engine.workflows.surface.export_stage);
7. ``report`` — HTML report (engine.report.html) with the pipeline and accuracy sections;
8. ``blend`` — ``OUT/sample.blend`` with the oriented cameras and targets (add-on
   ``pglab.import_project``), the textured mesh and orthographic renders (``pglab.render_ortho``)
   through ``addon.api``;
9. ``accuracy`` — against the truth: camera position RMSE (after a similarity to the truth when
   the datum is free), check-point RMSE against 1/5000 of the object size, mesh-to-truth
   distance percentiles (50/90/95 %) against the exact generator surface.

Exit code 1 when an accuracy bound fails or a stage fails.
"""
from __future__ import annotations

import argparse
import copy
import csv
import json
import os
import sys
import time
import traceback

import numpy as np

from engine.errors import InputError
from engine.io.jsonio import write_json
from engine.synthetic.mesh_distance import point_mesh_distance

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DEFAULT_DATA = os.path.join(HERE, "relief_sample")
IMAGE_EXT = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
SELF_CALIBRATE = ("f", "cx", "cy", "k1", "k2", "p1", "p2")
#: σ (m) of control coordinates given without one (points.csv without sX, gcp_list.txt)
CONTROL_SIGMA_DEFAULT_M = 0.001

#: accuracy bounds (checked at the end; a failing bound gives exit code 1)
BOUNDS = {
    # check-point RMSE (3D) ≤ object size / 5000 (issue 8)
    "check_rmse_3d_m": lambda size: size / 5000.0,
    # camera projection centres vs the truth (3D RMSE)
    "camera_position_rmse_m": lambda size: size / 1000.0,
    # 90 % of the reconstructed mesh surface within this distance of the true surface
    "mesh_distance_p90_m": lambda size: size / 500.0,
}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


class Stages:
    """Runs named stages, times them and records ``ok`` / ``skipped (...)`` / ``failed: ...``."""

    def __init__(self):
        self.table = {}
        self.failed = []

    def run(self, name, fn, *args, **kw):
        t0 = time.perf_counter()
        log(f"stage {name}: start")
        try:
            out = fn(*args, **kw)
            status = "ok"
        except _Skip as e:
            out, status = None, f"skipped ({e})"
        except Exception as e:  # noqa: BLE001 - a failed stage is reported, later stages go on
            out, status = None, f"failed: {type(e).__name__}: {e}"
            self.failed.append(name)
            traceback.print_exc()
        dt = time.perf_counter() - t0
        self.table[name] = {"status": status, "seconds": round(dt, 2)}
        log(f"stage {name}: {status} ({dt:.1f} s)")
        return out

    def skip(self, name, why):
        self.table[name] = {"status": f"skipped ({why})", "seconds": 0.0}
        log(f"stage {name}: skipped ({why})")


class _Skip(Exception):
    pass


def _progress(prefix):
    last = [-1.0, 0.0]

    def cb(frac, msg):
        now = time.time()
        if frac >= 1.0 or now - last[1] > 5.0:
            log(f"  {prefix} {100 * frac:5.1f} % {msg}")
            last[0], last[1] = frac, now
        return True
    return cb


# ============================================================================ dataset
class Dataset:
    """Photos, control, measurements, truth and hints of a data folder."""

    def __init__(self, folder: str):
        self.folder = os.path.abspath(folder)
        if not os.path.isdir(self.folder):
            raise InputError(folder, None, "folder", "dataset folder does not exist")
        imgdir = os.path.join(self.folder, "images")
        self.image_dir = imgdir if os.path.isdir(imgdir) else self.folder
        self.photos = sorted(f for f in os.listdir(self.image_dir) if f.lower().endswith(IMAGE_EXT))
        if len(self.photos) < 2:
            raise InputError(self.image_dir, None, "images", f"need at least 2 photos, found {len(self.photos)}")
        self.hints = {}
        p = os.path.join(self.folder, "dataset.json")
        if os.path.exists(p):
            with open(p, encoding="utf-8") as fh:
                self.hints = json.load(fh)
        self.truth = None
        p = os.path.join(self.folder, "truth.json")
        if os.path.exists(p):
            with open(p, encoding="utf-8") as fh:
                self.truth = json.load(fh)
        self.points = {}     # id -> dict(XYZ, sigma (3,) or None, role)
        self.measurements = []  # (image file, point id, (u, v))
        self.projection = None
        self._read_control()

    def _read_control(self):
        from engine.io.odm import read_gcp_list
        pc = os.path.join(self.folder, "points.csv")
        if os.path.exists(pc):
            with open(pc, encoding="utf-8-sig", newline="") as fh:
                rows = list(csv.reader(fh))
            head = [h.strip() for h in rows[0]]
            for col in ("point", "X", "Y", "Z"):
                if col not in head:
                    raise InputError(pc, 1, col, "missing column")
            for n, r in enumerate(rows[1:], 2):
                if not r or not "".join(r).strip() or r[0].lstrip().startswith("#"):
                    continue
                d = dict(zip(head, (c.strip() for c in r)))
                try:
                    XYZ = np.array([float(d["X"]), float(d["Y"]), float(d["Z"])])
                except ValueError:
                    raise InputError(pc, n, "X", "coordinates must be numbers") from None
                sig = None
                if d.get("sX"):
                    sig = np.array([float(d["sX"]), float(d.get("sY") or d["sX"]), float(d.get("sZ") or d["sX"])])
                role = d.get("role") or "control"
                if role not in ("control", "check"):
                    continue
                self.points[d["point"]] = {"XYZ": XYZ, "sigma": sig, "role": role}
        gl = os.path.join(self.folder, "gcp_list.txt")
        if os.path.exists(gl):
            g = read_gcp_list(gl)
            self.projection = " ".join(open(gl, encoding="utf-8").readline().split())
            for k, X in g.gcps.items():
                if k not in self.points:
                    self.points[k] = {"XYZ": np.asarray(X, float), "sigma": None, "role": "control"}
            self.measurements = [(o.image, o.gcp, np.asarray(o.uv, float)) for o in g.observations]
        if not self.measurements:
            for name in ("observations_approx.csv", "observations.csv"):
                p = os.path.join(self.folder, name)
                if os.path.exists(p):
                    with open(p, encoding="utf-8-sig", newline="") as fh:
                        rd = csv.DictReader(fh)
                        for n, r in enumerate(rd, 2):
                            try:
                                uv = np.array([float(r["x"]), float(r["y"])])
                            except (KeyError, ValueError):
                                raise InputError(p, n, "x", "pixel coordinates must be numbers") from None
                            img = r["image"]
                            if not img.lower().endswith(IMAGE_EXT):
                                img = next((f for f in self.photos if os.path.splitext(f)[0] == img), img)
                            self.measurements.append((img, r["point"], uv))
                    break

    @property
    def has_control(self) -> bool:
        return sum(p["role"] == "control" for p in self.points.values()) >= 3 and bool(self.measurements)

    def object_size(self) -> float | None:
        if "object_size_m" in self.hints:
            return float(self.hints["object_size_m"])
        if self.truth and "object_size_m" in self.truth:
            return float(self.truth["object_size_m"])
        return None

    def truth_image(self, image_id):
        """Truth entry of an image id (= photo file name), or None."""
        if not self.truth:
            return None
        ims = self.truth.get("images", {})
        base = os.path.splitext(os.path.basename(image_id))[0]
        return ims.get(image_id) or ims.get(base)


def prepare_photos(ds: Dataset, out: str, photos=None, downscale: float = 1.0):
    """Subset and/or downscale the photos into ``OUT/work/images`` (reduced runs, tests).

    Measurements and the truth camera are scaled with the photos (corner-origin pixels scale
    exactly: ``u' = s·u``).
    """
    if not photos and downscale == 1.0:
        return
    import cv2
    sel = [p for p in ds.photos if not photos or p in photos or os.path.splitext(p)[0] in photos]
    if len(sel) < 2:
        raise InputError("--photos", None, "photos", f"need at least 2 of the dataset's photos, got {sel}")
    wd = os.path.join(out, "work", "images")
    os.makedirs(wd, exist_ok=True)
    for f in sel:
        img = cv2.imread(os.path.join(ds.image_dir, f), cv2.IMREAD_COLOR)
        if downscale != 1.0:
            h, w = img.shape[:2]
            img = cv2.resize(img, (int(round(w * downscale)), int(round(h * downscale))), interpolation=cv2.INTER_AREA)
        cv2.imwrite(os.path.join(wd, f), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    ds.image_dir, ds.photos = wd, sel
    ds.measurements = [(i, p, uv * downscale) for i, p, uv in ds.measurements if i in sel]
    if ds.truth and downscale != 1.0:
        c = ds.truth["camera"]
        for k in ("f", "cx", "cy", "b1", "b2"):
            c[k] = c[k] * downscale
        c["width"], c["height"] = int(round(c["width"] * downscale)), int(round(c["height"] * downscale))


# ============================================================================ stages
def sfm_options(ds: Dataset, a):
    """The SfM options of the job: ``--sfm-size`` / ``--sfm-features``, else the dataset's hints
    ``sfm_max_image_size`` / ``sfm_max_num_features``, else the engine's defaults."""
    from engine.sfm.options import SfMOptions, option_default

    def pick(arg, hint, name):
        return arg if arg is not None else int(ds.hints.get(hint, option_default(SfMOptions, name)))
    return SfMOptions(max_image_size=pick(a.sfm_size, "sfm_max_image_size", "max_image_size"),
                      max_num_features=pick(a.sfm_features, "sfm_max_num_features", "max_num_features"),
                      num_threads=a.threads)


def stage_sfm(ds: Dataset, a):
    """SfM in the free frame (the georeferencing follows the target refinement)."""
    from engine.workflows.orient import GeoreferencePolicy, OrientOptions, orient_photos
    opt = OrientOptions(sfm=sfm_options(ds, a), georeference=GeoreferencePolicy.NONE)
    res = orient_photos([os.path.join(ds.image_dir, f) for f in ds.photos], opt, progress=_progress("sfm")).detail.sfm
    st = res.stats
    log(f"  sfm: {st['n_registered']}/{st['n_images']} images, {st['n_points']} points, mean reprojection "
        f"error {st.get('mean_reprojection_error_px', float('nan')):.3f} px")
    if st["n_registered"] < 2:
        raise RuntimeError("SfM oriented fewer than 2 images")
    return res


def _control_project(ds, sfm_project, measurements):
    """A copy of the SfM project with the dataset's control / check points and ``measurements``
    ``[(image, point, uv (2,), σ (2,) or None)]`` added (those of its photos and points)."""
    from engine.project import ObjectPoint, Observation
    from engine.workflows.orient import add_control
    p = copy.deepcopy(sfm_project)
    pts = [ObjectPoint(k, np.asarray(d["XYZ"], float).copy(), d["sigma"], d["role"]) for k, d in ds.points.items()]
    obs = [Observation(i, k, np.asarray(uv, float).copy(), s) for i, k, uv, s in measurements
           if i in p.images and k in ds.points]
    return add_control(p, pts, obs)


def _georeference(project, bundle=None, progress=None):
    """The workflow's georeferencing to the project's control: the similarity, then (with
    ``bundle`` options) the bundle with the control as weighted observations."""
    from engine.workflows.orient import GeoreferencePolicy, OrientOptions, orient_project
    opts = OrientOptions(georeference=GeoreferencePolicy.CONTROL, control_sigma_m=CONTROL_SIGMA_DEFAULT_M,
                         georeference_bundle=bundle is not None)
    if bundle is not None:
        opts.bundle = bundle
    return orient_project(project, "georeference", opts, progress)


def stage_targets(ds: Dataset, sfm_project, photos, a):
    """Approximate georeference → prediction → circle fit; returns the refined measurements."""
    from engine.measurement.measure import predict_point
    from engine.measurement.matching import circular_target_center, TargetNotFoundError
    p = _control_project(ds, sfm_project, [(i, k, uv, None) for i, k, uv in ds.measurements])
    ids = set(p.images)
    geo = _georeference(p).detail.result
    sim = geo.similarity
    log(f"  approximate georeference: scale {float(sim.m or float('nan')):.6g}; "
        f"check RMSE after the similarity [mm] "
        f"{[round(1000 * v, 2) for v in (geo.similarity_check['rmse'] or [])]}")
    diam = float(ds.hints.get("target_diameter_m", (ds.truth or {}).get("target_disc_diameter_m", 0.03)))
    by_image = {}
    for i, k, uv in ds.measurements:
        if i in ids and k in ds.points:
            by_image.setdefault(i, []).append((k, uv))
    refined, rows = [], []
    for iid, items in sorted(by_image.items()):
        img = p.images[iid]
        if not img.oriented:
            continue
        cam = p.camera_of(iid)
        grey = photos.grey(iid)
        for k, uv_approx in items:
            XYZ = ds.points[k]["XYZ"]
            pred = predict_point(p, XYZ).get(iid)
            start = pred if pred is not None else uv_approx
            depth = float(-(img.R().T @ (XYZ - img.X0))[2])
            r = cam.f * diam / 2 / max(depth, 1e-9)
            row = {"image": iid, "point": k, "approx_uv": uv_approx.tolist(),
                   "predicted_uv": None if pred is None else pred.tolist(), "radius_px_expected": r}
            try:
                c, std, info = circular_target_center(grey, start, (0.55 * r, 1.35 * r),
                                                     min_contrast=a.target_min_contrast)
                move = float(np.linalg.norm(np.asarray(c) - start))
                ok = move <= max(3.0 * a.approx_noise_px, 0.8 * r) and info["residual_rms"] <= 0.5
                row.update(uv=np.asarray(c).tolist(), std_uv=np.asarray(std).tolist(), move_px=move,
                           residual_rms=info["residual_rms"], ok=bool(ok),
                           reason="" if ok else f"moved {move:.1f} px / edge rms {info['residual_rms']:.2f}")
                if ok:
                    refined.append((iid, k, np.asarray(c, float), np.asarray(std, float)))
            except TargetNotFoundError as e:
                row.update(ok=False, reason=str(e))
            rows.append(row)
    n_ok = len(refined)
    log(f"  targets: {n_ok}/{len(rows)} measurements refined by the circle fit "
        f"(median move {np.median([r['move_px'] for r in rows if 'move_px' in r] or [np.nan]):.2f} px)")
    if sum(ds.points[k]["role"] == "control" for _, k, _, _ in refined) < 3:
        raise RuntimeError("fewer than 3 control measurements survived the refinement")
    return {"measurements": refined, "rows": rows, "approx_similarity_check_rmse_m": geo.similarity_check["rmse"]}


def stage_georeference(ds: Dataset, sfm_project, refined, a):
    """Similarity to the control + bundle with the control and self-calibration (the workflow's)."""
    from engine.adjustment.bundle import BundleOptions
    p = _control_project(ds, sfm_project, [(i, k, uv, np.maximum(2.0 * s, a.target_sigma_px))
                                           for i, k, uv, s in refined])
    res = _georeference(p, BundleOptions(self_calibrate=SELF_CALIBRATE, image_sigma_px=a.tie_sigma_px, snoop=True),
                        _progress("bundle"))
    geo, b = res.detail.result, res.bundle
    cr = b.check_rmse
    log(f"  bundle: sigma0 {b.sigma0:.3f}, redundancy {b.redundancy}, {b.iterations} iterations, "
        f"{len(b.blunders)} suspected blunders; check RMSE [mm] "
        f"{[round(1000 * v, 3) for v in cr] if cr else None}")
    return {"project": p, "bundle": b, "similarity": geo.similarity,
            "similarity_check_rmse_m": geo.similarity_check["rmse"]}


def surface_options(ds: Dataset, a):
    """The surface settings of this run (:class:`engine.workflows.surface.SurfaceOptions`).

    Each setting of :data:`engine.workflows.surface.SETTINGS` is the command-line value when
    given, else the dataset's own (``dataset.json`` ``"surface"``, ignored when ``--profile``
    is given), else the profile's (``--profile``, else the dataset's ``"profile"``, else
    ``standard``).  Without control the cloud is not voxel-filtered (the free SfM frame has no
    metric voxel size).  The export keeps world coordinates in OBJ / PLY (double) and shifts
    only the float32 glTF, and adds the dense cloud.
    """
    import engine.workflows.surface as wf
    own = {} if a.profile else dict(ds.hints.get("surface") or {})
    profile = a.profile or own.pop("profile", None)
    given = {k: getattr(a, k) for k in wf.SETTINGS if getattr(a, k, None) is not None}
    if given.get("mesh_voxel") == 0:
        given["mesh_voxel"] = None
    opt = wf.SurfaceOptions.from_profile(profile, **{**own, **given})
    if not ds.has_control:
        opt.mesh.voxel_size = None
    opt.mesh.num_threads = a.threads
    opt.export = wf.ExportOptions(origin=wf.OriginMode.FLOAT32, dense_cloud=True)
    opt.validate()
    return opt


def stage_dense(project, photos, opt):
    import engine.workflows.surface as wf
    res = wf.dense_stage(project, photos, opt, progress=_progress("dense"))
    log(f"  dense: {len(res.cloud.xyz)} points from {len(res.pairs)} pair candidates")
    return res


def stage_mesh(cloud, opt):
    import engine.workflows.surface as wf
    res = wf.mesh_stage(cloud, opt, progress=_progress("mesh"))
    log(f"  mesh: {len(res.faces)} faces, {len(res.vertices)} vertices (cloud {res.stats['points']} points)")
    return res


def stage_uv(mesh_result, opt):
    import engine.workflows.surface as wf
    mesh_uv, _ = wf.uv_stage(mesh_result.mesh, opt, progress=_progress("uv"))
    return mesh_uv


def stage_texture(mesh_uv, project, photos, opt):
    import engine.workflows.surface as wf
    return wf.texture_stage(mesh_uv, project, photos, opt, progress=_progress("texture"))


def _relief_plane(ds: Dataset, project, cloud, georeferenced: bool = True):
    """The ortho plane and the points that bound it: through the listed control points
    (dataset.json ``ortho_plane_points``) or fitted to the dense cloud (trimmed least squares).

    In a free SfM frame "up" is the mean photo y axis (world +Z means nothing there) and the
    extent is the 2–98 % range of the plane points (stray points do not blow up the raster).
    """
    from engine.ortho.orthophoto import OrthoPlane
    ims = [im for im in project.images.values() if im.oriented]
    toward = np.mean([im.X0 for im in ims], axis=0)
    up = np.array([0.0, 0.0, 1.0]) if georeferenced else np.mean([im.R()[:, 1] for im in ims], axis=0)
    ids = [k for k in ds.hints.get("ortho_plane_points", []) if k in ds.points]
    if len(ids) >= 3:
        P = np.array([ds.points[k]["XYZ"] for k in ids])
        return OrthoPlane.fit(P, up=up, toward=toward), P
    X = cloud.xyz
    keep = np.ones(len(X), bool)
    plane = None
    for _ in range(4):   # trimmed least squares: drop points far from the current plane
        plane = OrthoPlane.fit(X[keep], up=up, toward=toward)
        h = np.abs(plane.to_map(X)[:, 2])
        keep = h <= max(2.5 * np.median(h[keep]), 1e-9)
    ab = plane.to_map(X[keep])
    lo, hi = np.percentile(ab, 2, axis=0), np.percentile(ab, 98, axis=0)
    inner = np.all((ab >= lo) & (ab <= hi), axis=1)
    return plane, X[keep][inner]


def stage_ortho(ds: Dataset, project, cloud, photos, out, a, georeferenced=True):
    import engine.ortho.orthophoto as ortho
    import engine.workflows.ortho as wf
    from engine.surface.dsm import dsm_from_cloud
    plane, P = _relief_plane(ds, project, cloud, georeferenced)
    abh_p = plane.to_map(P)
    margin = float(ds.hints.get("ortho_margin_m", 0.05))
    a0, b0 = abh_p[:, 0].min() - margin, abh_p[:, 1].min() - margin
    a1, b1 = abh_p[:, 0].max() + margin, abh_p[:, 1].max() + margin
    gsd = float(a.ortho_gsd or ds.hints.get("ortho_gsd_m") or (max(a1 - a0, b1 - b0) / 1500.0))
    gsd_dem = 2.0 * gsd
    abh = plane.to_map(cloud.xyz)
    span = float(ds.hints.get("relief_depth_m", 0.25 * max(a1 - a0, b1 - b0)))
    sel = (abh[:, 0] >= a0) & (abh[:, 0] <= a1) & (abh[:, 1] >= b0) & (abh[:, 1] <= b1) & (np.abs(abh[:, 2]) <= span)
    if sel.sum() < 100:
        raise RuntimeError(f"only {int(sel.sum())} dense points on the ortho plane")
    relief = dsm_from_cloud(abh[sel], gsd_dem, stat="median", bounds=(a0, b0, a1, b1), fill_max_cells=6.0)
    # true ortho (occlusion test through the relief) where the relief is shallow and known to be
    # metric; in a free frame the relief band is deep and the occlusion marching slow
    true_ortho = bool(ds.hints.get("true_ortho", georeferenced))
    opt = ortho.OrthoOptions(true_ortho=true_ortho)  # the engine's defaults otherwise (as pglab ortho)
    name = "ortho_relief_plane"
    run = wf.orthophotos(project, photos, wf.OrthoSurface(plane, relief=relief), gsd, out, opt, mosaic=True,
                         bounds=(a0, b0, a1, b1), name=name, preview_max_size=None, progress=_progress("ortho"))
    res, files = run.outputs[0].result, run.outputs[0].files
    g = res.grid
    base = os.path.join(out, name)
    with open(base + ".json", "w", encoding="utf-8") as fh:
        json.dump({"plane": plane.to_dict(), "true_ortho": true_ortho, "frame": "plane coordinates a (right), b (up), metres; "
                   "world = origin + a·e1 + b·e2 + h·normal", "ortho": res.to_dict()}, fh, indent=1)
    files.append(base + ".json")
    log(f"  ortho: {g.width}×{g.height} px at {gsd:.5g} {'m' if georeferenced else 'SfM units'}, "
        f"coverage {res.coverage:.1%}")
    return {"plane": plane, "result": res, "files": files, "gsd_m": gsd}


def stage_export(out, mesh_uv, texture, cloud, opt):
    import engine.workflows.surface as wf
    return wf.export_stage(out, mesh_uv, texture, opt, cloud=cloud)


# ============================================================================ truth
def truth_surface(ds: Dataset):
    """``distance(points (N, 3)) -> (N,)`` to the true surface and its extent, or None.

    The embedded sample is regenerated exactly from :mod:`engine.synthetic.relief_sample`
    (full-resolution relief mesh + the ground plane, distances to both, the smaller taken);
    another truth gives a ``reference_mesh.ply``.
    """
    t = ds.truth or {}
    origin = np.asarray(t.get("origin", (0.0, 0.0, 0.0)), float)
    if t.get("generator") == "blend_samples/generate_sample.py":
        from engine.synthetic.relief_sample import slab_triangles
        step = float(t.get("reference_mesh", {}).get("relief_step_m", 0.0025))
        V, F = slab_triangles(step)
        Vw = V + origin
        G = 1.6
        lo, hi = origin + [-G, -G, -0.05], origin + [G, G, 1.6]

        def dist(P):
            P = np.asarray(P, float)
            d = point_mesh_distance(P, Vw, F)
            return np.minimum(d, np.abs(P[:, 2] - origin[2]))
        return dist, (lo, hi)
    p = os.path.join(ds.folder, (t.get("reference_mesh") or {}).get("file", "reference_mesh.ply"))
    if not t or not os.path.exists(p):
        return None
    from engine.io.ply import read_mesh_ply
    m = read_mesh_ply(p)
    V = np.asarray(m.vertices, float)
    if "local" in str((t.get("reference_mesh") or {}).get("frame", "")):
        V = V + origin
    F = np.asarray(m.faces, np.int64)
    return (lambda P: point_mesh_distance(P, V, F)), (V.min(0) - 0.02, V.max(0) + 0.02)


def accuracy(ds: Dataset, project, bundle, mesh, georeferenced: bool):
    """Numbers against the truth (and the check points, which need no truth file)."""
    from engine.geometry.rotation import matrix_from_opk, rotvec_from_matrix
    acc = {}
    if bundle is not None and bundle.check_rmse:
        cr = np.asarray(bundle.check_rmse, float)
        acc["check_rmse_m"] = cr.tolist()
        acc["check_rmse_3d_m"] = float(np.sqrt(np.sum(cr ** 2)))
        acc["n_check"] = len(bundle.check)
        acc["check_points_mm"] = {c["point"]: {"rays": c["rays"], "dX": 1000 * c["dX"], "dY": 1000 * c["dY"],
                                               "dZ": 1000 * c["dZ"]} for c in bundle.check}
    if ds.truth:
        ids, est, tru, dang = [], [], [], []
        for iid, im in project.images.items():
            t = ds.truth_image(iid)
            if t is None or not im.oriented:
                continue
            ids.append(iid)
            est.append(im.X0)
            tru.append(t["X0"])
            dang.append((im.R(), matrix_from_opk(*np.radians(t["opk_deg"]))))
        if len(ids) >= 3:
            est, tru = np.array(est), np.array(tru)
            if georeferenced:
                d = est - tru
                acc["camera_frame"] = "control (no transformation)"
                Rs = np.eye(3)
            else:
                from engine.geometry.transform3d import fit_similarity3d
                T = fit_similarity3d(est, tru)
                d = T.apply(est) - tru
                acc["camera_frame"] = "after a 7-parameter similarity to the truth (free datum)"
                Rs = T.rotation
            acc["camera_position_rmse_m"] = float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))
            acc["camera_position_rmse_xyz_m"] = np.sqrt(np.mean(d ** 2, axis=0)).tolist()
            acc["camera_angle_max_deg"] = float(max(np.degrees(np.linalg.norm(rotvec_from_matrix((Rs @ Re).T @ Rt)))
                                                    for Re, Rt in dang))
            acc["n_cameras"] = len(ids)
        tc = ds.truth.get("camera")
        if tc and project.cameras:
            c = next(iter(project.cameras.values()))
            acc["io_minus_truth"] = {k: float(getattr(c, k) - tc[k]) for k in ("f", "cx", "cy", "k1", "k2", "p1", "p2")}
    if mesh is not None and ds.truth and georeferenced:
        ts = truth_surface(ds)
        if ts is not None:
            import trimesh
            dist, (lo, hi) = ts
            P, _ = trimesh.sample.sample_surface(mesh, 40000, seed=1)
            inside = np.all((P >= lo) & (P <= hi), axis=1)
            d = dist(P[inside])
            P = P[inside]
            acc["mesh_distance_m"] = {f"p{q}": float(np.percentile(d, q)) for q in (50, 90, 95)}
            acc["mesh_samples"] = {"inside_truth_extent": int(inside.sum()), "outside": int((~inside).sum())}
            roi = (ds.truth or {}).get("relief_face_box")
            if roi:   # the carved face (the object of interest), world box
                lo_f, hi_f = np.asarray(roi[0], float), np.asarray(roi[1], float)
                face = np.all((P >= lo_f) & (P <= hi_f), axis=1)
                if face.sum() > 100:
                    acc["face_distance_m"] = {f"p{q}": float(np.percentile(d[face], q)) for q in (50, 90, 95)}
                    acc["mesh_samples"]["relief_face"] = int(face.sum())
            key = "face_distance_m" if "face_distance_m" in acc else "mesh_distance_m"
            acc["mesh_distance_p90_m"] = acc[key]["p90"]
            acc["mesh_distance_bound_on"] = "relief face" if key == "face_distance_m" else "whole mesh"
            # the mesh itself: components, floating pieces, open boundary, area
            from engine.surface.quality import completeness, mesh_report, sample_mesh
            Vm, Fm = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
            rep = mesh_report(Vm, Fm)
            acc["mesh_report"] = {k: rep[k] for k in ("components", "floating_components", "open_boundary_edges",
                                                      "open_boundary_length_m", "area_m2")}
            # completeness: the share of the TRUE relief face within 2 GSD of the mesh; GSD = 1.2 mm, the
            # object pixel of the sample at full resolution (issue 15's goal: ≥ 98 % within 2.4 mm)
            t = ds.truth
            if roi and t.get("generator") == "blend_samples/generate_sample.py":
                from engine.synthetic.relief_sample import slab_triangles
                Vt, Ft = slab_triangles(float(t.get("reference_mesh", {}).get("relief_step_m", 0.0025)))
                Vt = Vt + np.asarray(t.get("origin", (0.0, 0.0, 0.0)), float)
                Pt = sample_mesh(Vt, Ft, 200000, seed=2)
                Pt = Pt[np.all((Pt >= lo_f) & (Pt <= hi_f), axis=1)][:40000]
                gsd = 0.0012
                acc["completeness_relief_face"] = {"tolerance_m": 2 * gsd, "gsd_m": gsd, "truth_samples": int(len(Pt)),
                                                   "share": completeness(Pt, Vm, Fm, 2 * gsd)}
    return acc


def check_bounds(acc, size):
    out = {}
    if size is None:
        return out
    for k, f in BOUNDS.items():
        if k in acc:
            b = f(size)
            out[k] = {"value": acc[k], "bound": b, "ok": bool(acc[k] <= b)}
    return out


# ============================================================================ report / blend
def stage_report(out, project, bundle, ds, summary):
    import engine.report.html as rh
    truth = None
    if ds.truth:
        truth = {"images": {}, "points": {k: {"XYZ": v["XYZ"]} for k, v in (ds.truth.get("targets") or {}).items()}}
        for iid in project.images:
            t = ds.truth_image(iid)
            if t is not None:
                truth["images"][iid] = t
    extra = [("Pipeline stages", [{"stage": k, **v} for k, v in summary["stages"].items()])]
    if summary.get("accuracy"):
        flat = {}
        for k, v in summary["accuracy"].items():
            flat[k] = json.dumps(v) if isinstance(v, (dict, list)) else v
        extra.append(("Pipeline accuracy summary (cameras, IO, check points, mesh)", flat))
    if summary.get("bounds"):
        extra.append(("Bounds", [{"quantity": k, **v} for k, v in summary["bounds"].items()]))
    for name in ("ortho_relief_plane.png", "render_FRONT.png", "render_TOP.png"):
        p = os.path.join(out, name)
        if os.path.exists(p) and os.path.getsize(p) < 8e6:
            extra.append((f"Image: {name}", open(p, "rb").read()))
    path = rh.write_html_report(os.path.join(out, "report.html"), project, bundle,
                                title=f"Photogrammetry Lab — {os.path.basename(ds.folder)}", truth=truth,
                                extra_sections=extra)
    return path


def _targets_only(project):
    from engine.project import Project
    pts = {k: p for k, p in project.points.items() if p.role != "tie"}
    return Project(cameras=project.cameras, images=project.images, points=pts,
                   observations=[o for o in project.observations if o.point in pts])


def stage_blend(out, project, mesh_uv, texture, ds, a, render_planes):
    try:
        import bpy
    except ImportError:
        raise _Skip("bpy not installed") from None
    from engine.io.project_csv import write_project
    for k, im in project.images.items():
        if not im.file:
            im.file = k
    pdir = os.path.join(out, "work", "project_blend")
    write_project(_targets_only(project), pdir)
    import addon.api as api
    info = {}
    api.new_scene()
    api.import_project(pdir, image_dir=ds.image_dir)
    origin = np.asarray(api.scene_origin(), float)
    obj = None
    if mesh_uv is not None:
        V = np.asarray(mesh_uv.vertices, float) - origin
        F = np.asarray(mesh_uv.faces, np.int64)
        me = bpy.data.meshes.new("pglab_model")
        me.from_pydata(V.tolist(), [], F.tolist())
        me.update()
        if texture is not None and getattr(mesh_uv.visual, "uv", None) is not None:
            uv = np.asarray(mesh_uv.visual.uv, float)
            layer = me.uv_layers.new(name="UVMap")
            loops = np.zeros(len(me.loops), np.int64)
            me.loops.foreach_get("vertex_index", loops)
            layer.data.foreach_set("uv", uv[loops].astype(np.float32).ravel())
            tex = np.asarray(texture)[..., :3]
            h, w = tex.shape[:2]
            img = bpy.data.images.new("pglab_texture", w, h, alpha=False)
            rgba = np.concatenate([np.flipud(tex).astype(np.float32) / 255.0, np.ones((h, w, 1), np.float32)], axis=2)
            img.pixels.foreach_set(rgba.ravel())
            img.pack()
            mat = bpy.data.materials.new("pglab_model")
            mat.use_nodes = True
            nt = mat.node_tree
            bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
            tn = nt.nodes.new("ShaderNodeTexImage")
            tn.image = img
            nt.links.new(tn.outputs["Color"], bsdf.inputs["Base Color"])
            bsdf.inputs["Roughness"].default_value = 1.0
            me.materials.append(mat)
        obj = bpy.data.objects.new("pglab_model", me)
        bpy.context.scene.collection.objects.link(obj)
        info["mesh_object"] = obj.name
    renders = {}
    if obj is not None and render_planes:
        for pl in render_planes:
            try:
                meta = api.render_ortho(os.path.join(out, f"render_{pl}"), plane=pl, gsd=a.render_gsd, objects=[obj],
                                        samples=a.render_samples)
                renders[pl] = {k: meta.get(k) for k in ("width", "height", "gsd", "files") if k in meta} or True
            except Exception as e:  # noqa: BLE001 - one failed render does not lose the .blend
                renders[pl] = f"failed: {e}"
                log(f"  render {pl} failed: {e}")
    info["renders"] = renders
    path = os.path.abspath(os.path.join(out, "sample.blend"))
    api.save(path)
    info["blend"] = path
    return info


# ============================================================================ main
#: command-line flag → setting of engine.workflows.surface.SETTINGS (default None: see surface_options)
SURFACE_FLAGS = {"--dense-size": "dense_image_size", "--dense-pairs": "pairs_per_image", "--voxel": "mesh_voxel",
                 "--target-faces": "target_faces", "--texture-size": "texture_size"}


def add_surface_arguments(ap) -> None:
    """``--profile`` and the surface settings (defaults: surface_options, the engine's one table)."""
    from engine.workflows.surface import PROFILES, SETTINGS, Profile
    ap.add_argument("--profile", default=None, choices=[str(p) for p in Profile],
                    help="surface quality profile (default: the dataset's settings, else standard)")
    for flag, name in SURFACE_FLAGS.items():
        vals = ", ".join(f"{k} {v[name]}" for k, v in PROFILES.items() if name in v)
        ap.add_argument(flag, dest=name, type=float if name == "mesh_voxel" else int, default=None,
                        help=f"{SETTINGS[name][2]}; default: the dataset's, else the profile's"
                             + (f" ({vals})" if vals else "") + ("; 0 = off" if name == "mesh_voxel" else ""))


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description="the main job: photos + control → oriented cameras, textured mesh, "
                                             "orthophoto, report, .blend (docs/sample.md)")
    ap.add_argument("--data", default=DEFAULT_DATA, help="dataset folder (photos + GCP file); default the embedded sample")
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "sample"))
    ap.add_argument("--photos", default="", help="comma-separated subset of the photos (names with or without extension)")
    ap.add_argument("--downscale", type=float, default=1.0, help="scale the photos (and measurements) by this factor")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sfm-size", type=int, default=None,
                    help="SIFT image size (px); default the dataset's hint sfm_max_image_size, else the engine's")
    ap.add_argument("--sfm-features", type=int, default=None,
                    help="SIFT features per photo; default the dataset's hint sfm_max_num_features, else the engine's")
    add_surface_arguments(ap)
    ap.add_argument("--ortho-gsd", type=float, default=0.0, help="orthophoto pixel (m; 0 = dataset hint or auto)")
    ap.add_argument("--render-gsd", type=float, default=0.002, help="pixel of the Blender orthographic renders (m)")
    ap.add_argument("--render-samples", type=int, default=8)
    ap.add_argument("--approx-noise-px", type=float, default=2.0, help="σ of the approximate target measurements")
    ap.add_argument("--target-min-contrast", type=float, default=40.0,
                    help="smallest grey-value difference disc − background of a target (0-255)")
    ap.add_argument("--target-sigma-px", type=float, default=0.05, help="smallest σ of a refined target measurement")
    ap.add_argument("--tie-sigma-px", type=float, default=1.0, help="a-priori σ of the SfM tie points")
    ap.add_argument("--skip", default="", help="comma-separated stages to skip: dense,mesh,uv,texture,ortho,export,"
                                               "report,blend")
    ap.add_argument("--no-blend", action="store_true")
    ap.add_argument("--print-options", action="store_true",
                    help="print the SfM and surface options this run would use (JSON) and exit")
    return ap.parse_args(argv)


def options_json(ds: Dataset, a) -> dict:
    """The SfM and surface options of this run as JSON (``--print-options``; tests/test_defaults.py)."""
    sfm = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(sfm_options(ds, a)).items()
           if k != "progress"}
    return {"sfm": json.loads(json.dumps(sfm, default=str)), "surface": surface_options(ds, a).to_dict()}


def run(a) -> dict:
    t_start = time.time()
    out = os.path.abspath(a.out)
    os.makedirs(out, exist_ok=True)
    skip = {s.strip() for s in a.skip.split(",") if s.strip()}
    if a.no_blend:
        skip.add("blend")
    ds = Dataset(a.data)
    prepare_photos(ds, out, [p.strip() for p in a.photos.split(",") if p.strip()], a.downscale)
    log(f"dataset {ds.folder}: {len(ds.photos)} photos in {ds.image_dir}; {len(ds.points)} control/check "
        f"points, {len(ds.measurements)} image measurements; truth: {'yes' if ds.truth else 'no'}")
    sopt = surface_options(ds, a)
    S = Stages()
    notes = []
    sfm = S.run("sfm", stage_sfm, ds, a)
    if sfm is None:
        return _finish(out, ds, S, {}, {}, notes, t_start, None, None)
    from engine.workflows.photos import Photos
    photos = Photos(sfm.project, image_dir=ds.image_dir)  # image id = photo file name
    project, bundle, georef = sfm.project, sfm.bundle, False
    if ds.has_control:
        tg = S.run("targets", stage_targets, ds, sfm.project, photos, a)
        if tg is not None:
            geo = S.run("georeference", stage_georeference, ds, sfm.project, tg["measurements"], a)
            if geo is not None:
                project, bundle, georef = geo["project"], geo["bundle"], True
    else:
        S.skip("targets", "no control in the dataset")
        S.skip("georeference", "no control in the dataset")
        notes.append("no ground control: the result is in the free SfM frame (arbitrary origin, orientation "
                     "and scale); lengths are not metric")
    # ---------------------------------------------------------------- surface
    dense = mesh = mesh_uv = tex = orth = None
    if "dense" in skip:
        S.skip("dense", "--skip")
    else:
        dense = S.run("dense", stage_dense, project, photos, sopt)
    cloud = dense.cloud if dense is not None else None
    if cloud is not None and georef and "roi_margin_m" in ds.hints:
        # region of interest = bounding box of the control and check points + margin
        from engine.surface.mesh_clean import points_in_box, roi_from_points
        P = np.array([p["XYZ"] for p in ds.points.values()])
        m = float(ds.hints["roi_margin_m"])
        inside = points_in_box(cloud.xyz, roi_from_points(P, m))
        log(f"  region of interest (control ± {m} m): {int(inside.sum())} of {len(cloud)} dense points")
        cloud = cloud.subset(inside)
    for name in ("mesh", "uv", "texture"):
        if name in skip:
            S.skip(name, "--skip")
        elif name == "mesh" and cloud is not None:
            mesh = S.run("mesh", stage_mesh, cloud, sopt)
        elif name == "uv" and mesh is not None:
            mesh_uv = S.run("uv", stage_uv, mesh, sopt)
        elif name == "texture" and mesh_uv is not None:
            tex = S.run("texture", stage_texture, mesh_uv, project, photos, sopt)
        else:
            S.skip(name, "no input (an earlier stage did not run)")
    if "ortho" in skip or cloud is None:
        S.skip("ortho", "--skip" if "ortho" in skip else "no dense cloud")
    else:
        orth = S.run("ortho", stage_ortho, ds, project, cloud, photos, out, a, georef)
    if "export" in skip or mesh_uv is None or tex is None:
        S.skip("export", "--skip" if "export" in skip else "no textured mesh")
    else:
        S.run("export", stage_export, out, mesh_uv, tex.texture, cloud, sopt)
    photos.drop()
    acc = accuracy(ds, project, bundle, mesh.mesh if mesh is not None else None, georef)
    return _finish(out, ds, S, acc, {"orth": orth, "mesh_uv": mesh_uv, "tex": tex, "skip": skip, "a": a,
                                     "dense": dense, "mesh": mesh},
                   notes, t_start, project, bundle, georef=georef)


def _finish(out, ds, S, acc, parts, notes, t_start, project, bundle, georef=False):
    from engine.io.project_csv import write_project
    size = ds.object_size()
    bounds = check_bounds(acc, size) if georef else {}
    summary = {"dataset": ds.folder, "out": out, "photos": len(ds.photos), "georeferenced": georef, "notes": notes,
               "stages": S.table, "accuracy": acc, "bounds": bounds, "object_size_m": size}
    if project is not None:
        write_project(project, os.path.join(out, "project"))
        if bundle is not None:
            summary["bundle"] = {"sigma0": bundle.sigma0, "redundancy": bundle.redundancy,
                                 "iterations": bundle.iterations, "datum": bundle.datum,
                                 "cameras": bundle.cameras, "blunders": len(bundle.blunders)}
        skip = parts.get("skip", set())
        a = parts.get("a")
        if parts.get("dense") is not None:
            summary["dense"] = {"points": int(len(parts["dense"].cloud.xyz)), **{k: v for k, v in parts["dense"].stats.items()
                                                                               if isinstance(v, (int, float, str))}}
        if parts.get("mesh") is not None:
            summary["mesh"] = {"faces": int(len(parts["mesh"].faces)), "vertices": int(len(parts["mesh"].vertices))}
        if parts.get("orth") is not None:
            summary["ortho"] = {"files": parts["orth"]["files"], "gsd_m": parts["orth"]["gsd_m"],
                                "coverage": parts["orth"]["result"].coverage}
        planes = (ds.hints.get("render_planes") or ["TOP"]) if georef else []
        if a is not None and "blend" not in skip:
            tex = parts.get("tex")
            info = S.run("blend", stage_blend, out, project, parts.get("mesh_uv"),
                         tex.texture if tex is not None else None, ds, a, planes)
            if info:
                summary["blend"] = info
        else:
            S.skip("blend", "--skip / --no-blend")
        if a is not None and "report" not in skip:
            summary["report"] = S.run("report", stage_report, out, project, bundle, ds, summary)
        else:
            S.skip("report", "--skip")
    summary["seconds_total"] = round(time.time() - t_start, 1)
    summary["ok"] = not S.failed and all(b["ok"] for b in bounds.values())
    write_json(os.path.join(out, "pipeline.json"), summary, indent=1)
    text = summary_text(summary)
    with open(os.path.join(out, "summary.txt"), "w", encoding="utf-8") as fh:
        fh.write(text + "\n")
    print(text, flush=True)
    return summary


def summary_text(s) -> str:
    L = [f"Photogrammetry Lab — main job on {s['dataset']} ({s['photos']} photos)"]
    for k, v in s["stages"].items():
        L.append(f"  {k:<13} {v['status']:<40} {v['seconds']:7.1f} s")
    for n in s["notes"]:
        L.append(f"note: {n}")
    b = s.get("bundle")
    if b:
        cam = next(iter(b["cameras"].values()), {}) if b.get("cameras") else {}
        L.append(f"bundle: datum {b['datum']}, sigma0 {b['sigma0']:.3f}, redundancy {b['redundancy']}, "
                 f"{b['iterations']} iterations, f {cam.get('f', float('nan')):.2f} px")
    acc = s.get("accuracy") or {}
    if "check_rmse_m" in acc:
        L.append("check-point RMSE [mm]: X %.3f  Y %.3f  Z %.3f  3D %.3f  (%d points)" % (
            *(1000 * np.asarray(acc["check_rmse_m"])), 1000 * acc["check_rmse_3d_m"], acc["n_check"]))
    if "camera_position_rmse_m" in acc:
        L.append(f"camera position RMSE vs truth [mm]: {1000 * acc['camera_position_rmse_m']:.3f} "
                 f"({acc['camera_frame']}); largest attitude error {acc['camera_angle_max_deg']:.4f} deg")
    if "io_minus_truth" in acc:
        L.append("IO − truth: " + ", ".join(f"{k} {v:+.3g}" for k, v in acc["io_minus_truth"].items()))
    for key, what in (("mesh_distance_m", "whole mesh"), ("face_distance_m", "relief face")):
        if key in acc:
            m = acc[key]
            L.append(f"mesh-to-truth distance, {what} [mm]: 50 % {1000 * m['p50']:.2f}, 90 % {1000 * m['p90']:.2f}, "
                     f"95 % {1000 * m['p95']:.2f}")
    if "mesh_report" in acc:
        r = acc["mesh_report"]
        L.append(f"mesh: {r['components']} component(s), floating components {r['floating_components']}, "
                 f"{r['open_boundary_edges']} open boundary edges ({r['open_boundary_length_m']:.3f} m), "
                 f"area {r['area_m2']:.4f} m²")
    if "completeness_relief_face" in acc:
        c = acc["completeness_relief_face"]
        L.append(f"completeness, relief face: {100 * c['share']:.2f} % of the true surface within "
                 f"{1000 * c['tolerance_m']:.2f} mm (2 GSD) of the mesh")
    for k, v in (s.get("bounds") or {}).items():
        L.append(f"  {'OK  ' if v['ok'] else 'FAIL'} {k} = {v['value']:.6g} (bound {v['bound']:.6g})")
    L.append(f"{'OK' if s['ok'] else 'FAILED'} — outputs in {s['out']}"
             f" ({s['seconds_total']:.0f} s)")
    return "\n".join(L)


def main(argv=None) -> int:
    if argv is None and "--" in sys.argv:
        argv = sys.argv[sys.argv.index("--") + 1:]
    a = parse_args(argv)
    try:
        if a.print_options:
            print(json.dumps(options_json(Dataset(a.data), a), indent=1))
            return 0
        s = run(a)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0 if s["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
