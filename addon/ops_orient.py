"""``pglab.orient``: resection, DLT, stepwise stereo, SfM (pycolmap) and bundle adjustment.

All computation is the engine's; this module only picks the inputs from the scene's project,
calls the engine and turns its result into the stored form (:func:`orient_project`, no bpy,
so it also runs in the worker thread of the modal operator):

``resection``  :func:`engine.orientation.resection.resect_image` per photo (control points), then tie
               points intersected (:func:`engine.geometry.intersection.intersect_project`).
``dlt``        :func:`engine.orientation.dlt.dlt` per photo on raw pixels relative to the image centre
               (as ``pglab dlt``); the exterior orientation of its decomposition is kept.
``stepwise``   relative orientation (:func:`engine.orientation.relative_orientation.relative_orientation`)
               → model (:func:`engine.orientation.model.form_model`) → absolute orientation
               (:func:`engine.orientation.absolute_orientation.absolute_orientation`, ``orient_model``) of
               the chosen pair, as ``pglab model --absolute``.
``sfm``        :func:`engine.sfm.reconstruction.run_sfm` on the photos, then :func:`engine.sfm.reconstruction.georeference`
               to the control points measured in them (≥ 3), else the free SfM frame.
``bundle``     :func:`engine.adjustment.bundle.bundle_adjust` (self-calibration, robust loss, data
               snooping, blunder removal; un-oriented photos initialised by the engine).

Check-point RMSE: bundle/SfM from the bundle's check-point intersection; resection/DLT by
intersecting the check points from the oriented photos; stepwise from the absolute
orientation.  SfM and bundle are long: in the UI they run as a modal operator (worker thread,
progress bar and status text, ESC cancels and leaves the scene unchanged); in background mode
(``bpy.app.background``) or with ``modal=False`` they run synchronously.
"""
from __future__ import annotations

import math
import os
import threading

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from .operators import guarded

__all__ = ["PGLAB_OT_orient", "CLASSES", "orient_project", "OrientJob", "parse_self_calibrate"]

METHOD_ITEMS = [
    ("resection", "Resection", "Space resection of each photo from its control points"),
    ("dlt", "DLT", "Direct linear transformation per photo (≥ 6 non-coplanar control points)"),
    ("stepwise", "Stepwise Stereo", "Relative + absolute orientation of the pair Left/Right"),
    ("sfm", "SfM", "Structure from motion (pycolmap), georeferenced to the control points"),
    ("bundle", "Bundle Adjustment", "Bundle block adjustment of all photos"),
]
LONG_METHODS = ("sfm", "bundle")


def parse_self_calibrate(text: str) -> tuple:
    """``"f, cx,cy"`` → ``("f", "cx", "cy")``; unknown names raise ``InputError``."""
    from engine.geometry.camera import IO_PARAMS
    from engine.errors import InputError
    names = tuple(n.strip() for n in (text or "").split(",") if n.strip())
    bad = [n for n in names if n not in IO_PARAMS]
    if bad:
        raise InputError("self_calibrate", None, "parameter",
                         f"unknown {', '.join(bad)} (expected some of {', '.join(IO_PARAMS)})")
    return names


# ============================================================================ helpers (no bpy)
def _rmse3(rows):
    import numpy as np
    if not rows:
        return None
    A = np.array(rows, float).reshape(-1, 3)
    out = []
    for k in range(3):
        col = A[:, k][np.isfinite(A[:, k])]
        out.append(float(np.sqrt(np.mean(col ** 2))) if len(col) else None)
    return out


def _check_errors(project):
    """Check points intersected from the oriented photos: rows ``{point, kind, vX, vY, vZ}``."""
    import numpy as np
    from engine.geometry.intersection import intersect_project
    ids = [k for k, p in project.points.items()
           if p.role == "check" and p.XYZ is not None and np.all(np.isfinite(p.XYZ))]
    if not ids:
        return []
    res = intersect_project(project, set(ids))
    rows = []
    for pid in ids:
        if pid in res:
            d = res[pid].XYZ - project.points[pid].XYZ
            rows.append({"point": pid, "kind": "check", "vX": float(d[0]), "vY": float(d[1]), "vZ": float(d[2])})
    return rows


def _intersect_ties(project) -> int:
    """Coordinates of tie points seen in ≥ 2 oriented photos (in place); returns their number."""
    from engine.geometry.intersection import intersect_project
    ties = {k for k, p in project.points.items() if p.role == "tie"}
    if not ties:
        return 0
    res = intersect_project(project, ties)
    for pid, r in res.items():
        project.points[pid].XYZ = r.XYZ.copy()
    return len(res)


def _pooled_sigma0(parts):
    num = sum(s * s * r for s, r in parts if s is not None and r > 0)
    red = sum(r for s, r in parts if s is not None and r > 0)
    return (math.sqrt(num / red) if red > 0 else None), int(sum(r for _, r in parts))


def _per_image(project, images, solve, what):
    """Run ``solve(iid)`` for the chosen photos; photos with too little control are skipped."""
    from engine.errors import DegenerateGeometryError
    targets = list(images) if images else [
        iid for iid in project.images if len(project.image_points(iid, ("control",))[0]) > 0]
    if not targets:
        from engine.errors import TooFewPointsError
        raise TooFewPointsError(f"{what}: no photo has measured control points")
    done, errors = {}, []
    for iid in targets:
        if iid not in project.images:
            from engine.errors import InputError
            raise InputError("image", None, "image", f"unknown image {iid!r}")
        try:
            done[iid] = solve(iid)
        except DegenerateGeometryError as err:
            if images:
                raise
            errors.append((iid, err))
    if not done:
        raise errors[0][1]
    return done, [f"{iid}: {type(e).__name__}: {e}" for iid, e in errors]


def _orient_resection(project, images):
    from engine.orientation.resection import resect_image

    def solve(iid):
        r = resect_image(project, iid, use_initial=project.images[iid].oriented)
        project.images[iid].X0, project.images[iid].opk = r.X0.copy(), r.opk.copy()
        return r

    done, warnings = _per_image(project, images, solve, "resection")
    n_tie = _intersect_ties(project)
    rows = [{"image": iid, "point": pid, "vx": float(v[0]), "vy": float(-v[1])}  # photo y up → pixel v down
            for iid, r in done.items() for pid, v in zip(r.ids, r.residuals)]
    s0, red = _pooled_sigma0([(r.sigma0, r.redundancy) for r in done.values()])
    check = _check_errors(project)
    return {"method": "resection", "sigma0": s0, "redundancy": red, "control_rmse": None,
            "check_rmse": _rmse3([[c["vX"], c["vY"], c["vZ"]] for c in check]),
            "image_residuals": rows, "point_residuals": check, "warnings": warnings,
            "details": {"images": {iid: r.to_dict() for iid, r in done.items()}, "tie_points_intersected": n_tie}}


def _orient_dlt(project, images):
    import numpy as np
    from engine.orientation.dlt import dlt

    def solve(iid):
        cam = project.camera_of(iid)
        ids, uv, XYZ = project.image_points(iid, ("control",))
        ok = np.all(np.isfinite(XYZ), axis=1)
        ids = [i for i, m in zip(ids, ok) if m]
        uv, XYZ = uv[ok], XYZ[ok]
        # raw pixels relative to the image centre, y up (the DLT absorbs the principal point)
        xy = np.column_stack([uv[:, 0] - cam.width / 2.0, cam.height / 2.0 - uv[:, 1]])
        r = dlt(xy, XYZ, ids=ids)
        project.images[iid].X0 = np.asarray(r.decomposition.X0, float).copy()
        project.images[iid].opk = np.asarray(r.decomposition.opk, float).copy()
        return r

    done, warnings = _per_image(project, images, solve, "DLT")
    n_tie = _intersect_ties(project)
    rows = [{"image": iid, "point": pid, "vx": float(v[0]), "vy": float(-v[1])}
            for iid, r in done.items() for pid, v in zip(r.ids, r.residuals)]
    s0, red = _pooled_sigma0([(r.sigma0, r.redundancy) for r in done.values()])
    check = _check_errors(project)
    details = {}
    for iid, r in done.items():
        d = r.to_dict()
        cam = project.camera_of(iid)
        d["cx_px"] = cam.width / 2.0 + r.decomposition.x0
        d["cy_px"] = cam.height / 2.0 - r.decomposition.y0
        details[iid] = d
    return {"method": "dlt", "sigma0": s0, "redundancy": red, "control_rmse": None,
            "check_rmse": _rmse3([[c["vX"], c["vY"], c["vZ"]] for c in check]),
            "image_residuals": rows, "point_residuals": check, "warnings": warnings,
            "details": {"images": details, "tie_points_intersected": n_tie}}


def _orient_stepwise(project, left, right):
    import numpy as np
    from engine.orientation.absolute_orientation import absolute_orientation, orient_model
    from engine.errors import DegenerateGeometryError, InputError
    from engine.orientation.model import form_model
    from engine.orientation.relative_orientation import pair_photo_coords, relative_orientation

    for iid in (left, right):
        if iid not in project.images:
            raise InputError("stepwise", None, "image", f"unknown image {iid!r} (choose Left and Right photos)")
    if left == right:
        raise InputError("stepwise", None, "right", "left and right photo are the same")
    ids, xl, xr, fl, fr = pair_photo_coords(project, left, right)
    ro = relative_orientation(xl, xr, fl, fr, method="dependent", ids=ids)
    cam_l, cam_r = ro.model_cameras()
    m = form_model(xl, xr, cam_l, cam_r, fl, fr, ids=ids, names=(left, right), orientation_dof=5)
    known = [i for i in m.ids if i in project.points and project.points[i].XYZ is not None
             and project.points[i].role in ("control", "check")]
    if not known:
        raise DegenerateGeometryError("the model has no control points: absolute orientation impossible")
    idx = [m.ids.index(i) for i in known]
    checks = [i for i in known if project.points[i].role == "check"]
    ao = absolute_orientation(m.xyz[idx], np.array([project.points[i].XYZ for i in known], float), ids=known,
                              kind="similarity", check_ids=checks)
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
            rows.append({"image": left, "point": pid, "vx": float(v[0]), "vy": float(-v[1])})
            rows.append({"image": right, "point": pid, "vx": float(v[2]), "vy": float(-v[3])})
    pres = [{"point": str(i), "kind": "control", "vX": float(v[0]), "vY": float(v[1]), "vZ": float(v[2])}
            for i, v in ao.residuals.items()]
    pres += [{"point": str(i), "kind": "check", "vX": float(v[0]), "vY": float(v[1]), "vZ": float(v[2])}
             for i, v in ao.check_errors.items()]
    return {"method": "stepwise", "sigma0": ao.sigma0, "redundancy": int(ao.redundancy),
            "control_rmse": list(ao.rmse_control), "check_rmse": list(ao.rmse_check) if ao.check_ids else None,
            "image_residuals": rows, "point_residuals": pres, "warnings": list(ro.warnings),
            "details": {"relative_orientation": ro.to_dict(), "absolute": om.to_dict(),
                        "sigma0_relative_px": ro.sigma0}}


def _bundle_options(opts, progress):
    from engine.adjustment.bundle import BundleOptions
    return BundleOptions(self_calibrate=parse_self_calibrate(opts.get("self_calibrate", "")),
                         robust=opts.get("robust", "none"),
                         snoop=bool(opts.get("snoop") or opts.get("remove_blunders")),
                         remove_blunders=bool(opts.get("remove_blunders")),
                         image_sigma_px=float(opts.get("image_sigma_px", 1.0)), progress=progress)


def _orient_bundle(project, opts, progress):
    from engine.adjustment.bundle import bundle_adjust
    from .scene_project import normalize_result
    r = bundle_adjust(project, _bundle_options(opts, progress))
    out = normalize_result("bundle", r)
    if r.removed:
        out["warnings"] = list(out["warnings"]) + [f"removed {len(r.removed)} blunder(s): " + ", ".join(
            f"{b['image']}/{b['point']} (w={b['w']:.1f})" for b in r.removed[:5])]
    return out


def _orient_sfm(project, opts, progress):
    import numpy as np
    from engine.project import Project
    from engine.sfm.reconstruction import SfMOptions, georeference, run_sfm
    from .scene_project import normalize_result

    paths = opts.get("photo_paths") or {}
    if len(paths) < 2:
        from engine.errors import InputError
        raise InputError("images", None, "file", f"SfM needs at least 2 photos on disk, found {len(paths)}")
    by_base = {os.path.basename(p): iid for iid, p in paths.items()}
    so = SfMOptions(max_image_size=int(opts.get("max_image_size", 2000)),
                    self_calibrate=parse_self_calibrate(opts.get("self_calibrate", "f,k1")) or ("f", "k1"),
                    progress=progress)
    r = opts.get("run_sfm", run_sfm)(list(paths.values()), so)
    sfm = r.project
    out = Project(cameras=dict(sfm.cameras), path=project.path)
    rename = {}
    for sid, im in sfm.images.items():
        nid = by_base.get(os.path.basename(sid), sid)
        rename[sid] = nid
        im.id = nid
        if nid in project.images:
            im.file = project.images[nid].file or im.file
        out.images[nid] = im
    for iid, im in project.images.items():  # photos SfM could not orient keep their camera
        if iid not in out.images:
            out.images[iid] = im
            out.cameras.setdefault(im.camera, project.cameras[im.camera])
    out.points = dict(sfm.points)
    out.observations = []
    for o in sfm.observations:
        o.image = rename.get(o.image, o.image)
        out.observations.append(o)
    ctrl = {k: p.XYZ for k, p in project.points.items() if p.role in ("control", "check")
            and p.XYZ is not None and np.all(np.isfinite(p.XYZ))}
    obs = [(o.image, o.point, float(o.uv[0]), float(o.uv[1])) for o in project.observations
           if o.point in ctrl and o.image in out.images]
    checks = [k for k in ctrl if project.points[k].role == "check"]
    n_ctrl = len({o[1] for o in obs if o[1] not in checks})
    warnings = []
    sfm_summary = {"registered": list(r.registered), "unregistered": list(r.unregistered), "stats": r.stats}
    details = {}
    if n_ctrl >= 3:
        sig = {k: (project.points[k].sigma if project.points[k].sigma is not None else 0.01) for k in ctrl}
        g = georeference(out, ctrl, obs, check_ids=checks, sigma=sig,
                         self_calibrate=parse_self_calibrate(opts.get("self_calibrate", "")), progress=progress)
        res = normalize_result("sfm", g.bundle) if g.bundle is not None else normalize_result("sfm", {})
        details = res.get("details") or {}
        details["similarity"] = g.similarity.to_dict()
        details["similarity_check"] = g.to_dict()["similarity_check"]
    else:
        warnings.append(f"not georeferenced: {n_ctrl} control point(s) measured in the photos (need 3); "
                        "the SfM frame is arbitrary")
        res = normalize_result("sfm", r.bundle) if r.bundle is not None else normalize_result("sfm", {})
        details = res.get("details") or {}
        for k, p in project.points.items():
            if p.role in ("control", "check") and k not in out.points:
                out.points[k] = p
    res["method"] = "sfm"
    res["warnings"] = list(res.get("warnings") or []) + warnings
    details = dict(details) if isinstance(details, dict) else {}
    details["sfm"] = sfm_summary  # the bundle's to_dict() (points, residuals, …) plus the SfM summary
    res["details"] = details
    if r.unregistered:
        res["warnings"].append(f"{len(r.unregistered)} photo(s) not oriented: {', '.join(r.unregistered[:5])}")
    return res, out


def orient_project(project, method: str, opts: dict | None = None, progress=None):
    """Orient ``project`` (modified in place, or replaced for SfM) with ``method``.

    Returns ``(project, result)`` with ``result`` the normalised dict of
    :func:`addon.scene_project.normalize_result`.  Pure engine code (no bpy).
    """
    opts = dict(opts or {})
    images = [i for i in (opts.get("images") or []) if i]
    if method == "resection":
        return project, _orient_resection(project, images)
    if method == "dlt":
        return project, _orient_dlt(project, images)
    if method == "stepwise":
        return project, _orient_stepwise(project, opts.get("left", ""), opts.get("right", ""))
    if method == "bundle":
        return project, _orient_bundle(project, opts, progress)
    if method == "sfm":
        res, new = _orient_sfm(project, opts, progress)
        return new, res
    from engine.errors import InputError
    raise InputError("method", None, "method", f"unknown orientation method {method!r}")


# ============================================================================ modal job
class OrientJob:
    """A worker thread running :func:`orient_project`; progress and cancellation are polled.

    ``progress(fraction, message)`` (the engine callback) records the state and returns False
    once :meth:`cancel` was called, which makes the engine raise ``Cancelled``.
    """

    def __init__(self, project, method, opts):
        self.project, self.method, self.opts = project, method, opts
        self.fraction, self.message = 0.0, "starting"
        self.cancelled = False
        self.done = False
        self.output = None
        self.error = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def progress(self, fraction, message):
        self.fraction = float(fraction)
        self.message = str(message)
        return not self.cancelled

    def _run(self):
        try:
            self.output = orient_project(self.project, self.method, self.opts, self.progress)
        except BaseException as err:  # noqa: BLE001 - handed to the main thread
            self.error = err
        finally:
            self.done = True

    def start(self):
        self.thread.start()
        return self

    def cancel(self):
        self.cancelled = True

    def wait(self, timeout=None):
        self.thread.join(timeout)
        return self.done


# ============================================================================ operator
class PGLAB_OT_orient(Operator):
    """Orient the photos (resection, DLT, stepwise stereo, SfM or bundle adjustment); updates cameras and points"""

    bl_idname = "pglab.orient"
    bl_label = "Orient"
    bl_options = {'REGISTER', 'UNDO'}

    method: EnumProperty(name="Method", items=METHOD_ITEMS, default="resection")
    images: StringProperty(name="Images", default="",
                           description="Comma-separated photos for resection/DLT (empty: all with control)")
    left: StringProperty(name="Left", default="", description="Left photo (stepwise)")
    right: StringProperty(name="Right", default="", description="Right photo (stepwise)")
    self_calibrate: StringProperty(name="Self-calibrate", default="",
                                   description="IO parameters to estimate, e.g. f,cx,cy,k1,k2,p1,p2")
    robust: EnumProperty(name="Robust", default="none",
                         items=[("none", "None", ""), ("huber", "Huber", ""), ("cauchy", "Cauchy", "")])
    snoop: BoolProperty(name="Data Snooping", default=False)
    remove_blunders: BoolProperty(name="Remove Blunders", default=False)
    image_sigma_px: FloatProperty(name="σ image [px]", default=1.0, min=1e-4)
    max_image_size: IntProperty(name="SfM Image Size", default=2000, min=-1,
                                description="SfM features on photos downscaled to this size (px, −1 = full)")
    modal: BoolProperty(name="Run in Background", default=True, options={'SKIP_SAVE'},
                        description="SfM / bundle: run in a worker thread with a progress bar (UI only)")

    _job = None
    _timer = None

    # ------------------------------------------------------------------ inputs
    def _opts(self, context):
        from .scene_project import photo_path
        opts = {"images": [s.strip() for s in self.images.split(",") if s.strip()], "left": self.left,
                "right": self.right, "self_calibrate": self.self_calibrate, "robust": self.robust,
                "snoop": self.snoop, "remove_blunders": self.remove_blunders,
                "image_sigma_px": self.image_sigma_px, "max_image_size": self.max_image_size}
        if self.method == "sfm":
            paths = {}
            for item in context.scene.pglab.images:
                p = photo_path(context.scene, item)
                if p is not None:
                    paths[item.name] = p
            opts["photo_paths"] = paths
            if _SFM_OVERRIDE is not None:
                opts["run_sfm"] = _SFM_OVERRIDE
        return opts

    def _finish(self, context, project, result):
        from .scene_project import store_project
        counts = store_project(context.scene, project, result, method=self.method)
        s0 = result.get("sigma0")
        msg = f"{self.method}: σ0 = " + ("-" if s0 is None else f"{s0:.4g}")
        chk = result.get("check_rmse")
        if chk:
            msg += "; check RMSE " + " ".join("-" if v is None else f"{v:.4f}" for v in chk) + " m"
        msg += f"; {counts['cameras']} cameras"
        for w in (result.get("warnings") or [])[:3]:
            self.report({'WARNING'}, str(w))
        return msg

    def execute(self, context):
        if self.method in LONG_METHODS and self.modal and not bpy.app.background and context.window is not None:
            return self._start_modal(context)

        def work():
            from .scene_project import project_from_scene
            project = project_from_scene(context.scene)
            opts = self._opts(context)
            project, result = orient_project(project, self.method, opts)
            return self._finish(context, project, result)

        return guarded(self, context, work)

    # ------------------------------------------------------------------ modal
    def _start_modal(self, context):
        def prepare():
            from .scene_project import project_from_scene
            project = project_from_scene(context.scene)
            opts = self._opts(context)
            parse_self_calibrate(self.self_calibrate)  # fail now, not in the thread
            self._job = OrientJob(project, self.method, opts).start()
            return {'RUNNING_MODAL'}

        out = guarded(self, context, prepare)
        if out != {'RUNNING_MODAL'}:
            return out
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        context.workspace.status_text_set(f"PGLab {self.method}: starting (Esc cancels)")
        return {'RUNNING_MODAL'}

    def _cleanup(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        try:
            context.workspace.status_text_set(None)
        except (AttributeError, TypeError):
            pass

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
            context.workspace.status_text_set(f"PGLab {self.method}: cancelling…")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        context.window_manager.progress_update(int(100 * job.fraction))
        context.workspace.status_text_set(f"PGLab {self.method}: {100 * job.fraction:.0f} % {job.message}"
                                          " (Esc cancels)")
        if not job.done:
            return {'RUNNING_MODAL'}
        self._cleanup(context)

        def finish():
            if job.error is not None:
                raise job.error
            project, result = job.output
            return self._finish(context, project, result)

        return guarded(self, context, finish)

    def cancel(self, context):
        if self._job is not None:
            self._job.cancel()
            self._job.wait(30)
        self._cleanup(context)


#: Test hook: a replacement for ``engine.sfm.reconstruction.run_sfm`` (same signature), None = the real one.
_SFM_OVERRIDE = None

CLASSES = (PGLAB_OT_orient,)
