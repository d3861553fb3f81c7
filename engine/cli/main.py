"""``pglab`` command-line interface (also ``python -m engine``).

Exit codes: 0 success, 2 bad input (message ``file:line: field: problem`` on stderr),
3 degenerate geometry (named error on stderr).  ``--json FILE`` writes machine-readable
results; the terminal gets a readable table.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys

import numpy as np

from ..errors import InputError, DegenerateGeometryError

EXIT_OK, EXIT_INPUT, EXIT_GEOMETRY = 0, 2, 3


# ----------------------------------------------------------------------------- output helpers
from ..report.text import table  # noqa: E402  (re-exported for scripts)


def write_json(path: str, data) -> None:
    """Write JSON atomically (a temporary file renamed into place)."""
    from ..io.atomic import write_files_atomically
    write_files_atomically({path: json.dumps(data, indent=2, default=_json_default) + "\n"})


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def _fmt_sigma0(s):
    return "-" if s is None else f"{s:.4f}"


# ----------------------------------------------------------------------------- subcommands
def _load_project(path):
    from ..io.project_csv import read_project
    return read_project(path)


def _require_image(project, image_id, path):
    if image_id not in project.images:
        raise InputError(os.path.join(path, "images.csv"), None, "image", f"unknown image '{image_id}'")


def cmd_info(a):
    p = _load_project(a.project)
    s = p.summary()
    print(table([[k, v] for k, v in s.items()], ["item", "count"]))
    return s


def cmd_resection(a):
    from ..orientation.resection import resect_image
    p = _load_project(a.project)
    _require_image(p, a.image, a.project)
    r = resect_image(p, a.image, roles=tuple(a.roles.split(",")), use_initial=not a.no_initial)
    d = r.to_dict()
    d["image"] = a.image
    cam = p.camera_of(a.image)
    print(f"Space resection of image {a.image} ({len(r.residuals)} control points, start: {r.initial_method})")
    sd = d["std"]
    rows = [["X0 [m]", d["X0"][0], sd["X0"]], ["Y0 [m]", d["X0"][1], sd["Y0"]], ["Z0 [m]", d["X0"][2], sd["Z0"]],
            ["omega [deg]", d["omega_deg"], sd["omega_deg"]], ["phi [deg]", d["phi_deg"], sd["phi_deg"]],
            ["kappa [deg]", d["kappa_deg"], sd["kappa_deg"]]]
    print(table(rows, ["parameter", "value", "std"], ".6f"))
    print(f"sigma0 = {_fmt_sigma0(r.sigma0)} px   redundancy = {r.redundancy}   iterations = {r.iterations}")
    res_rows = [[row["id"], row["vx"], row["vy"]] for row in d["residuals"]]
    hdr = ["point", "vx [px]", "vy [px]"]
    if cam.pixel_size_mm:
        res_rows = [r_ + [r_[1] * cam.pixel_size_mm * 1000, r_[2] * cam.pixel_size_mm * 1000] for r_ in res_rows]
        hdr += ["vx [um]", "vy [um]"]
    print(table(res_rows, hdr, ".3f"))
    return d


def cmd_dlt(a):
    from ..orientation.dlt import dlt
    p = _load_project(a.project)
    _require_image(p, a.image, a.project)
    cam = p.camera_of(a.image)
    ids, uv, XYZ = p.image_points(a.image, tuple(a.roles.split(",")))
    # DLT in photo coordinates relative to the image centre (x right, y up), pixels, raw
    # measurements (the DLT absorbs the principal point; distortion is not modelled).
    xy = np.column_stack([uv[:, 0] - cam.width / 2.0, cam.height / 2.0 - uv[:, 1]])
    r = dlt(xy, XYZ, ids=ids)
    d = r.to_dict()
    dec = r.decomposition
    d["image"] = a.image
    d["cx_px"] = cam.width / 2.0 + dec.x0
    d["cy_px"] = cam.height / 2.0 - dec.y0
    print(f"DLT of image {a.image} ({len(ids)} control points, flatness {r.flatness:.3f})")
    rows = [["f [px]", dec.f], ["cx [px]", d["cx_px"]], ["cy [px]", d["cy_px"]], ["lambda", dec.lam], ["m", dec.m],
            ["X0 [m]", dec.X0[0]], ["Y0 [m]", dec.X0[1]], ["Z0 [m]", dec.X0[2]],
            ["omega [deg]", math.degrees(dec.opk[0])], ["phi [deg]", math.degrees(dec.opk[1])],
            ["kappa [deg]", math.degrees(dec.opk[2])]]
    print(table(rows, ["parameter", "value"], ".6f"))
    print(f"sigma0 = {_fmt_sigma0(r.sigma0)} px   redundancy = {r.redundancy}")
    print(table([[row["id"], row["vx"], row["vy"]] for row in d["residuals"]], ["point", "vx [px]", "vy [px]"], ".3f"))
    return d


def cmd_intersect(a):
    from ..geometry.intersection import intersect_project
    p = _load_project(a.project)
    if a.resect:
        from ..orientation.resection import resect_image
        for iid, img in p.images.items():
            try:
                r = resect_image(p, iid, use_initial=img.oriented)
            except DegenerateGeometryError as e:
                print(f"image {iid}: not resected ({e})", file=sys.stderr)
                continue
            img.X0, img.opk = r.X0, r.opk
    n_or = sum(1 for i in p.images.values() if i.oriented)
    if n_or < 2:
        raise DegenerateGeometryError(f"intersection needs ≥ 2 oriented images, the project has {n_or}")
    ids = a.points.split(",") if a.points else None
    res = intersect_project(p, ids)
    rows, out = [], {}
    for pid, r in res.items():
        pt = p.points.get(pid)
        role = pt.role if pt else "tie"
        dd = r.to_dict()
        dd["role"] = role
        if pt is not None and pt.XYZ is not None and np.all(np.isfinite(pt.XYZ)):
            dd["difference"] = [float(v) for v in r.XYZ - pt.XYZ]
        out[pid] = dd
        rows.append([pid, role, len(r.residuals), *r.XYZ, *r.std, r.max_ray_angle_deg])
    print(f"Intersection of {len(res)} points from {n_or} oriented images")
    print(table(rows, ["point", "role", "rays", "X", "Y", "Z", "sX", "sY", "sZ", "angle[deg]"], ".4f"))
    chk = [v["difference"] for v in out.values() if v["role"] in ("check", "control") and "difference" in v]
    summary = {"points": out}
    if chk:
        D = np.array(chk)
        summary["rmse_vs_known"] = [float(v) for v in np.sqrt(np.mean(D ** 2, axis=0))]
        print("RMSE against known coordinates [m]: X %.4f  Y %.4f  Z %.4f" % tuple(summary["rmse_vs_known"]))
    return summary


def _read_pair(src_path, dst_path, dims):
    from ..io.project_csv import read_point_list
    ids1, P1, _ = read_point_list(src_path, dims)
    ids2, P2, s2 = read_point_list(dst_path, dims)
    idx2 = {k: i for i, k in enumerate(ids2)}
    common = [k for k in ids1 if k in idx2]
    if not common:
        raise InputError(dst_path, None, "id", f"no point ids in common with {src_path}")
    i1 = [ids1.index(k) for k in common]
    i2 = [idx2[k] for k in common]
    w = None
    if s2 is not None:
        s = s2[i2]
        if np.all(np.isfinite(s)) and np.all(s > 0):
            w = 1.0 / s ** 2
    return common, P1[i1], P2[i2], w


def cmd_transform2d(a):
    from ..geometry.transform2d import fit_transform2d
    ids, src, dst, w = _read_pair(a.source, a.target, 2)
    t = fit_transform2d(a.type, src, dst, weights=w)
    d = t.to_dict()
    print(f"2D {a.type} transformation from {len(ids)} points")
    print(table([[n, v, s] for n, v, s in zip(t.param_names, t.params, t.std if t.std is not None else [None] * len(t.params))],
                ["parameter", "value", "std"], ".8g"))
    print(f"sigma0 = {_fmt_sigma0(t.sigma0)}   redundancy = {t.redundancy}")
    print(table([[r["id"], r["vx"], r["vy"], r["v"]] for r in t.residual_table(ids)], ["point", "vx", "vy", "|v|"], ".4f"))
    d["residual_table"] = t.residual_table(ids)
    return d


def cmd_transform3d(a):
    from ..geometry import transform3d as t3
    ids, src, dst, w = _read_pair(a.source, a.target, 3)
    fn = {"similarity": t3.fit_similarity3d, "affine9": t3.fit_affine3d, "affine12": t3.fit_affine12}[a.type]
    t = fn(src, dst, weights=w)
    d = t.to_dict()
    print(f"3D {a.type} transformation from {len(ids)} points")
    std = t.std if getattr(t, "std", None) is not None else [None] * len(t.params)
    print(table([[n, v, s] for n, v, s in zip(t.param_names, t.params, std)], ["parameter", "value", "std"], ".8g"))
    print(f"sigma0 = {_fmt_sigma0(t.sigma0)}   redundancy = {t.redundancy}")
    rt = t.residual_table(ids)
    print(table([[r["id"], r["vX"], r["vY"], r["vZ"]] for r in rt], ["point", "vX", "vY", "vZ"], ".4f"))
    d["residual_table"] = rt
    return d


def cmd_interior(a):
    from ..orientation.interior import fit_fiducials, read_fiducials_csv
    names, measured, calibrated = read_fiducials_csv(a.fiducials)
    io = fit_fiducials(measured, calibrated, model=a.model, ids=names)
    d = io.to_dict()
    print(f"Fiducial interior orientation ({a.model}, {len(names)} marks)")
    t = io.transform
    print(table([[n, v] for n, v in zip(t.param_names, t.params)], ["parameter", "value"], ".10g"))
    print(f"sigma0 = {_fmt_sigma0(t.sigma0)} px   redundancy = {t.redundancy}")
    rt = t.residual_table(names)
    print(table([[r["id"], r["vx"], r["vy"]] for r in rt], ["mark", "vx [px]", "vy [px]"], ".3f"))
    return d


def _parse_selfcal(text):
    from ..geometry.camera import IO_PARAMS
    if not text:
        return ()
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in IO_PARAMS]
    if bad:
        raise InputError("--self-calibrate", None, "parameter", f"unknown {bad} (expected {', '.join(IO_PARAMS)})")
    return names


def _progress_printer(enabled):
    if not enabled:
        return None

    def cb(fraction, message):
        print(f"  [{fraction * 100:5.1f} %] {message}", file=sys.stderr, flush=True)
        return True
    return cb


def _add_bundle_arguments(p) -> None:
    """The bundle adjustment options of ``adjust`` and ``report`` (read by :func:`_bundle_options`)."""
    p.add_argument("--self-calibrate", default="", metavar="f,cx,cy,k1,...", help="IO parameters to estimate")
    p.add_argument("--robust", default="none", choices=["none", "huber", "cauchy"])
    p.add_argument("--snoop", action="store_true", help="Baarda data snooping (w-test) report")
    p.add_argument("--remove-blunders", action="store_true", help="remove the worst |w| > 3.29 and re-adjust")
    p.add_argument("--datum", default="auto", choices=["auto", "control", "gnss", "free", "fixed_image"])
    p.add_argument("--fixed-image", default=None, help="image held fixed for --datum fixed_image")
    p.add_argument("--sigma-px", type=float, default=1.0, help="σ of image points without their own σ")


def _bundle_options(a):
    """``BundleOptions`` from the arguments of :func:`_add_bundle_arguments` (and ``--progress``)."""
    from ..adjustment.bundle import BundleOptions
    return BundleOptions(self_calibrate=_parse_selfcal(a.self_calibrate), robust=a.robust,
                         snoop=a.snoop or a.remove_blunders, remove_blunders=a.remove_blunders, datum=a.datum,
                         fixed_image=a.fixed_image, image_sigma_px=a.sigma_px,
                         progress=_progress_printer(a.progress))


def cmd_adjust(a):
    from ..adjustment.bundle import bundle_adjust
    from ..report.text import bundle_report_text
    p = _load_project(a.project)
    r = bundle_adjust(p, _bundle_options(a))
    d = r.to_dict()
    print(bundle_report_text(d))
    if a.out:
        from ..io.project_csv import write_project
        write_project(p, a.out)
        print(f"adjusted project written to {a.out}")
    if a.colmap:
        from ..io.colmap_text import write_colmap_text
        write_colmap_text(p, a.colmap)
        print(f"adjusted model written as COLMAP text to {a.colmap}")
    return d


def cmd_bal(a):
    from ..adjustment.bal_adjust import solve_bal
    r = solve_bal(a.file, max_iterations=a.max_iterations, drop_behind=not a.keep_behind,
                  progress=_progress_printer(a.progress))
    print(table([[k, v] for k, v in r.items() if not isinstance(v, (list, dict))], ["item", "value"], ".8g"))
    return r


def _pair_photo_coords(p, left, right, path):
    """Common points of two images: ids and distortion-free photo coordinates (px) of both."""
    from ..orientation.relative_orientation import pair_photo_coords
    for iid in (left, right):
        _require_image(p, iid, path)
    return pair_photo_coords(p, left, right)


def _print_ro(ro, left, right):
    d = ro.to_dict()
    print(f"Relative orientation {left} → {right} ({ro.method} pair, {ro.solver}, {len(ro.ids)} points)")
    std = ro.std if ro.std is not None else [None] * 5
    rows = []
    for n, v, s_ in zip(ro.names, ro.params, std):
        ang = not n.startswith("b")
        rows.append([n, math.degrees(v) if ang else v, None if s_ is None else (math.degrees(s_) if ang else s_),
                     "deg" if ang else "model"])
    print(table(rows, ["parameter", "value", "std", "unit"], ".6f"))
    print(f"sigma0 = {_fmt_sigma0(ro.sigma0)} px   redundancy = {ro.redundancy}   iterations = {ro.iterations}")
    print(table([[i, float(py)] for i, py in zip(ro.ids, ro.y_parallax)], ["point", "p_y [px]"], ".3f"))
    for w in ro.warnings:
        print(f"warning: {w}")
    return d


def cmd_relative(a):
    from ..orientation.relative_orientation import relative_orientation
    p = _load_project(a.project)
    ids, xl, xr, fl, fr = _pair_photo_coords(p, a.left, a.right, a.project)
    ro = relative_orientation(xl, xr, fl, fr, method=a.method, bx=a.bx, ids=ids)
    return _print_ro(ro, a.left, a.right)


def cmd_model(a):
    from ..orientation.model import form_model
    from ..orientation.relative_orientation import relative_orientation
    p = _load_project(a.project)
    ids, xl, xr, fl, fr = _pair_photo_coords(p, a.left, a.right, a.project)
    ro = relative_orientation(xl, xr, fl, fr, method=a.method, bx=a.bx, ids=ids)
    d = {"relative_orientation": _print_ro(ro, a.left, a.right)}
    cam_l, cam_r = ro.model_cameras()
    m = form_model(xl, xr, cam_l, cam_r, fl, fr, ids=ids, names=(a.left, a.right), orientation_dof=5)
    print(f"Model of {a.left}-{a.right}: {len(m.ids)} points (model units, bx = {a.bx})")
    print(table([[i, *x, float(py)] for i, x, py in zip(m.ids, m.xyz, m.py)], ["point", "x", "y", "z", "p_y [px]"], ".5f"))
    d["model"] = m.to_dict()
    if a.absolute:
        from ..orientation.absolute_orientation import absolute_orientation, orient_model
        known = [(i, p.points[i]) for i in m.ids if i in p.points and p.points[i].XYZ is not None
                 and p.points[i].role in ("control", "check")]
        if not known:
            raise DegenerateGeometryError("the model has no control points: absolute orientation impossible")
        kid = [i for i, _ in known]
        idx = [m.ids.index(i) for i in kid]
        ao = absolute_orientation(m.xyz[idx], np.array([pt.XYZ for _, pt in known]), ids=kid, kind=a.absolute,
                                  check_ids=[i for i, pt in known if pt.role == "check"])
        om = orient_model(m, ao)
        d["absolute"] = om.to_dict()
        print(f"Absolute orientation ({a.absolute}): {len(ao.control_ids)} control, {len(ao.check_ids)} check points, "
              f"sigma0 = {_fmt_sigma0(ao.sigma0)} m, scale {ao.transform.m:.6g}")
        rows = []
        for name, e in om.eo.items():
            sd = e["std"] if e["std"] is not None else [None] * 6
            rows.append([name, *e["X0"], *np.degrees(e["opk"]), sd[0], sd[1], sd[2]])
        print(table(rows, ["image", "X0", "Y0", "Z0", "omega", "phi", "kappa", "sX0", "sY0", "sZ0"], ".4f"))
        if ao.check_ids:
            print("check RMSE X %s  Y %s  Z %s" % tuple("-" if v is None else f"{v:.4f}" for v in ao.rmse_check))
        print(table([[i, *x] for i, x in om.points.items()], ["point", "X", "Y", "Z"], ".4f"))
    if a.model_csv:
        from ..io.atomic import write_files_atomically
        write_files_atomically({a.model_csv: "id,x,y,z\n" + "".join(
            f"{i},{x[0]!r},{x[1]!r},{x[2]!r}\n" for i, x in zip(m.ids, m.xyz))})
        print(f"model coordinates written to {a.model_csv}")
    return d


def cmd_absolute(a):
    from ..orientation.absolute_orientation import absolute_orientation
    ids, src, dst, w = _read_pair(a.model, a.control, 3)
    check = set(a.check.split(",")) if a.check else None
    r = absolute_orientation(src, dst, ids=ids, kind=a.type, check_ids=check)
    d = r.to_dict()
    print(f"Absolute orientation ({a.type}) from {len(r.control_ids)} control points, {len(r.check_ids)} check points")
    T = r.transform
    std = T.std if T.std is not None else [None] * len(T.params)
    print(table([[n, v, s_] for n, v, s_ in zip(T.param_names, T.params, std)], ["parameter", "value", "std"], ".8g"))
    print(f"sigma0 = {_fmt_sigma0(r.sigma0)}   redundancy = {r.redundancy}")
    for title, rows in (("control residuals [transformed − given]", r.residuals),
                        ("check-point errors [transformed − given]", r.check_errors)):
        if rows:
            print(title)
            print(table([[i, *[float(x) for x in v]] for i, v in rows.items()], ["point", "vX", "vY", "vZ"], ".4f"))
    if r.check_ids:
        print("check RMSE X %s  Y %s  Z %s" % tuple("-" if v is None else f"{v:.4f}" for v in r.rmse_check))
    return d


def cmd_epipolar(a):
    from ..orientation import epipolar as ep
    p = _load_project(a.project)
    for iid in (a.left, a.right):
        _require_image(p, iid, a.project)
    il, ir = p.images[a.left], p.images[a.right]
    cl, cr = p.camera_of(a.left), p.camera_of(a.right)
    d = {"left": a.left, "right": a.right}
    if il.oriented and ir.oriented:
        F = ep.fundamental_from_orientation(cl, il.R(), il.X0, cr, ir.R(), ir.X0)
        d["source"] = "orientation"
    else:
        obs_l = {o.point: o for o in p.observations_of_image(a.left)}
        obs_r = {o.point: o for o in p.observations_of_image(a.right)}
        ids = [k for k in obs_l if k in obs_r]
        if len(ids) < 8:
            raise DegenerateGeometryError(f"{a.left}/{a.right} are not oriented and share only {len(ids)} points "
                                          "(the fundamental matrix from points needs 8)")
        u1 = cl.undistort_pixels(np.array([obs_l[k].uv for k in ids]))
        u2 = cr.undistort_pixels(np.array([obs_r[k].uv for k in ids]))
        F, info = ep.fundamental_from_points(u1, u2, robust=a.robust)
        d["source"] = "points"
        d["rms_sampson_px"] = float(info["rms"])
        print(f"F from {len(ids)} common points: RMS Sampson distance {info['rms']:.3f} px")
    e1, e2 = ep.epipoles(F)
    d["F"] = F.tolist()
    d["epipoles"] = [np.asarray(e1).tolist(), np.asarray(e2).tolist()]
    print("Fundamental matrix (ideal pixels, x2ᵀ F x1 = 0):")
    print(table([list(r) for r in F], ["c1", "c2", "c3"], ".6e"))
    if il.oriented and ir.oriented:
        rect = ep.normal_case_rectification(cl, il.R(), il.X0, cr, ir.R(), ir.X0)
        d["normal_case"] = {"f": rect.f, "cx": rect.cx, "cy": rect.cy, "width": rect.width, "height": rect.height,
                            "baseline": float(rect.baseline)}
        print(f"normal case: f = {rect.f:.2f} px, {rect.width} x {rect.height} px, base {rect.baseline:.4f}")
        if a.out:
            from PIL import Image as PILImage
            os.makedirs(a.out, exist_ok=True)
            for which, img, iid in ((1, il, a.left), (2, ir, a.right)):
                src = os.path.join(a.image_dir or os.path.join(a.project, "images"), img.file or f"{iid}.jpg")
                if not os.path.exists(src):
                    raise InputError(os.path.join(a.project, "images.csv"), None, "file", f"image file not found: {src}")
                arr = np.asarray(PILImage.open(src).convert("L"), dtype=float)
                out = ep.resample_normal_case(arr, rect, which=which, method=a.resampling)
                out = np.nan_to_num(out, nan=0.0).clip(0, 255).astype(np.uint8)
                dst = os.path.join(a.out, f"{iid}_normal.png")
                PILImage.fromarray(out).save(dst)
                print(f"wrote {dst}")
    elif a.out:
        raise DegenerateGeometryError("normal-case images need both images oriented (run pglab adjust first)")
    return d


def cmd_block(a):
    from ..adjustment import block_models as bm
    from ..io.project_csv import read_point_list
    import glob
    files = sorted(glob.glob(os.path.join(a.models, "*.csv")))
    if not files:
        raise InputError(a.models, None, "folder", "no model files (*.csv with id,x,y,z) found")
    models = {}
    for fpath in files:
        ids, xyz, _ = read_point_list(fpath, 3)
        models[os.path.splitext(os.path.basename(fpath))[0]] = {i: tuple(x) for i, x in zip(ids, xyz)}
    ids, XYZ, sig = read_point_list(a.control, 3)
    control = {i: (tuple(x) + ((float(s_),) if sig is not None else ())) for i, x, s_ in
               zip(ids, XYZ, sig if sig is not None else [None] * len(ids))}
    fn = {"planimetric": bm.planimetric_block_adjustment, "height": bm.height_block_adjustment,
          "iterate": bm.iterate_planimetric_height, "spatial": bm.spatial_block_adjustment}[a.method]
    r = fn(models, control, sigma_model=a.sigma)
    d = r.to_dict()
    print(f"Block adjustment by independent models ({a.method}): {len(models)} models")
    for k in ("n_unknowns", "n_observations", "redundancy", "sigma0", "iterations"):
        if k in d:
            print(f"  {k}: {d[k]}")
    rows = [[v["id"], v.get("kind"), v.get("n_models"), v.get("X"), v.get("Y"), v.get("Z"), v.get("sX"), v.get("sY"),
             v.get("sZ")] for v in (d.get("points") or [])]
    if rows:
        print(table(rows, ["point", "kind", "models", "X", "Y", "Z", "sX", "sY", "sZ"], ".4f"))
    return d


def cmd_measure(a):
    from ..measurement.measure import measure_point
    p = _load_project(a.project)
    img_dir = a.image_dir or os.path.join(a.project, "images")
    cache = {}

    def load(iid):
        if iid not in cache:
            from PIL import Image as PILImage
            img = p.images[iid]
            path = os.path.join(img_dir, img.file or iid)
            if not os.path.exists(path):
                raise InputError(os.path.join(a.project, "images.csv"), None, "file", f"image file not found: {path}")
            cache[iid] = np.asarray(PILImage.open(path).convert("L"), dtype=float) / 255.0
        return cache[iid]

    if a.point not in p.points and not p.observations_of_point(a.point):
        raise InputError(os.path.join(a.project, "points.csv"), None, "point", f"unknown point '{a.point}'")
    r = measure_point(p, a.point, load, reference=a.reference, method=a.method, half_size=a.half_size,
                      radius_px_range=(a.r_min, a.r_max), max_move_px=a.max_move)
    print(f"Point {a.point}: XYZ {r.XYZ[0]:.4f} {r.XYZ[1]:.4f} {r.XYZ[2]:.4f}; reference {r.reference or '-'}")
    rows = []
    for row in r.rows:
        pu = row["predicted_uv"]
        uv = row["uv"]
        rows.append([row["image"], None if pu is None else float(pu[0]), None if pu is None else float(pu[1]),
                     None if uv is None else float(uv[0]), None if uv is None else float(uv[1]),
                     "yes" if row["ok"] else "no", row["reason"]])
    print(table(rows, ["image", "pred u", "pred v", "u", "v", "ok", "reason"], ".2f"))
    if a.out:
        from ..io.project_csv import write_project
        write_project(p, a.out)
        print(f"{len(r.added)} new measurement(s); project written to {a.out}")
    return r.to_dict()


def cmd_sfm(a):
    from ..sfm.reconstruction import SfMOptions, run_sfm, georeference
    from ..io.project_csv import write_project
    if not a.verbose:  # COLMAP's own INFO lines; warnings and errors still show
        import pycolmap
        pycolmap.logging.minloglevel = 1
    opts = SfMOptions(max_image_size=a.max_size, matcher=a.matcher, self_calibrate=_parse_selfcal(a.self_calibrate),
                      progress=_progress_printer(True))
    r = run_sfm(a.images, opts)
    d = {"sfm": r.to_dict()}
    st = r.stats
    print(f"SfM: {len(r.registered)}/{len(r.registered) + len(r.unregistered)} images oriented, "
          f"mean reprojection error {st.get('mean_reprojection_error_px', float('nan')):.3f} px")
    for cid, c in r.project.cameras.items():
        print(f"  camera {cid}: f {c.f:.2f} px, cx {c.cx:.2f}, cy {c.cy:.2f}, k1 {c.k1:.5f}")
    if r.unregistered:
        print(f"  not oriented: {', '.join(r.unregistered)}")
    if a.gcp:
        from ..io.odm import metric_gcps, read_gcp_list
        gl = read_gcp_list(a.gcp)
        gcps, crs = metric_gcps(gl)
        obs = [(o.image, o.gcp, float(o.uv[0]), float(o.uv[1])) for o in gl.observations if o.image in r.project.images]
        check = tuple(a.check.split(",")) if a.check else ()
        g = georeference(r.project, gcps, obs, check_ids=check, sigma=a.gcp_sigma,
                         self_calibrate=_parse_selfcal(a.self_calibrate))
        d["georeference"] = g.to_dict()
        d["crs"] = crs
        gd = d["georeference"]
        print(f"georeferenced to {len(gcps)} GCPs ({crs}); see result.json for residuals")
        b = gd.get("bundle") or {}
        for key in ("control", "check"):
            part = b.get(key) or {}
            if part.get("rmse"):
                print(f"  {key} RMSE X %s  Y %s  Z %s" % tuple("-" if v is None else f"{v:.4f}" for v in part["rmse"]))
    elif a.gps or a.geo:
        from ..sfm.gps import georeference_with_gps
        gps = _geo_txt_project(a.geo, r.project) if a.geo else a.images
        g = georeference_with_gps(r, gps, frame="utm" if a.geo else "enu",
                                  self_calibrate=_parse_selfcal(a.self_calibrate))
        d["gps"] = g.to_dict()
        print(f"georeferenced to the camera positions ({'geo.txt' if a.geo else 'EXIF GPS'}): "
              f"{len(g.used)} used, {len(g.rejected)} rejected, residual RMS {g.gps_rms:.3f} m")
    write_project(r.project, a.out)
    write_json(os.path.join(a.out, "result.json"), d)
    print(f"project written to {a.out} (result.json inside)")
    return d


def _geo_txt_project(path, project):
    """Camera positions of an ODM geo.txt as a Project of GNSS observations (metric frame)."""
    from ..io.odm import read_geo_txt
    from ..io.exif import utm_forward, utm_zone
    from ..project import Image as PImage, Project as PProject
    geo = read_geo_txt(path)
    out = PProject()
    kind = geo.crs.get("type")
    if kind == "wgs84":
        lon0 = float(np.mean([e.xyz[0] for e in geo.images.values()]))
        zone = utm_zone(lon0)
    for name, e in geo.images.items():
        x = np.asarray(e.xyz, float).copy()
        if kind == "wgs84":
            E, N = utm_forward(x[1], x[0], zone, x[1] >= 0)
            x[:2] = [float(E), float(N)]
        if not np.isfinite(x[2]):
            x[2] = 0.0
        h, v = e.accuracy if e.accuracy is not None else (5.0, 10.0)
        out.images[name] = PImage(name, "", name, X0=x, sigma_X0=np.array([h, h, v], float))
    return out


def cmd_plan(a):
    from ..planning.flight_plan import FlightCamera, plan_flight, write_photo_centres_csv
    cam = FlightCamera.from_pixels(a.f_mm, a.width_px, a.height_px, a.pixel_um)
    if a.area:
        xy = [float(v) for v in a.area.split(",")]
        if len(xy) % 2 or len(xy) < 4:
            raise InputError("--area", None, "area", "give X1,Y1,X2,Y2 (rectangle corners) or a polygon X1,Y1,X2,Y2,X3,Y3,…")
        area = np.array(xy).reshape(-1, 2)
        if len(area) == 2:
            (x0, y0), (x1, y1) = area
            area = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    else:
        raise InputError("--area", None, "area", "missing")
    plan = plan_flight(cam, area, scale=a.scale, gsd_m=a.gsd, forward_overlap=a.p, side_overlap=a.q,
                       speed_m_s=a.speed, image_motion_px=a.image_motion_px, terrain_height_m=a.terrain,
                       direction_deg=a.direction)
    print(plan.table())
    if a.out:
        write_photo_centres_csv(plan, a.out)
        print(f"photo centres written to {a.out}")
    return plan.to_dict()


# ----------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pglab", description="Photogrammetry Lab engine command line")
    sub = ap.add_subparsers(dest="command", required=True)

    def add(name, fn, help_):
        p = sub.add_parser(name, help=help_)
        p.set_defaults(func=fn)
        p.add_argument("--json", metavar="FILE", help="write machine-readable results to FILE")
        return p

    p = add("info", cmd_info, "summarise a project folder")
    p.add_argument("project")
    p = add("resection", cmd_resection, "space resection of one image from control points")
    p.add_argument("project")
    p.add_argument("--image", required=True)
    p.add_argument("--roles", default="control", help="point roles used as control (default: control)")
    p.add_argument("--no-initial", action="store_true", help="ignore the approximate EO in images.csv")
    p = add("dlt", cmd_dlt, "DLT of one image (≥ 6 non-coplanar control points)")
    p.add_argument("project")
    p.add_argument("--image", required=True)
    p.add_argument("--roles", default="control")
    p = add("intersect", cmd_intersect, "intersect all points seen in ≥ 2 oriented images")
    p.add_argument("project")
    p.add_argument("--points", help="comma-separated point ids (default: all)")
    p.add_argument("--resect", action="store_true", help="first resect every image from its control")
    p = add("transform2d", cmd_transform2d, "2D transformation between two point lists")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--type", default="affine", choices=["similarity", "affine", "projective", "poly2", "poly3"])
    p = add("transform3d", cmd_transform3d, "3D transformation between two point lists")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--type", default="similarity", choices=["similarity", "affine9", "affine12"])
    p = add("adjust", cmd_adjust, "bundle block adjustment of a project folder")
    p.add_argument("project")
    _add_bundle_arguments(p)
    p.add_argument("--out", help="write the adjusted project folder here")
    p.add_argument("--colmap", help="write the adjusted model as COLMAP text (cameras/images/points3D.txt) here")
    p.add_argument("--progress", action="store_true", help="print progress lines on stderr")
    p = add("bal", cmd_bal, "solve a BAL problem (Snavely camera model)")
    p.add_argument("file")
    p.add_argument("--max-iterations", type=int, default=100)
    p.add_argument("--keep-behind", action="store_true", help="keep observations behind their camera")
    p.add_argument("--progress", action="store_true")
    for name, fn, hlp in (("relative", cmd_relative, "relative orientation of an image pair (coplanarity)"),
                          ("model", cmd_model, "relative orientation + model coordinates of a pair")):
        p = add(name, fn, hlp)
        p.add_argument("project")
        p.add_argument("--left", required=True)
        p.add_argument("--right", required=True)
        p.add_argument("--method", default="dependent", choices=["dependent", "independent"])
        p.add_argument("--bx", type=float, default=1.0, help="fixed base component (model scale)")
        if name == "model":
            p.add_argument("--model-csv", help="write id,x,y,z model coordinates here")
            p.add_argument("--absolute", choices=["similarity", "affine9"],
                           help="then orient the model on the project's control points (stepwise solution)")
    p = add("absolute", cmd_absolute, "absolute orientation of a model to control (7 or 9 parameters)")
    p.add_argument("model", help="model point list id,x,y,z")
    p.add_argument("control", help="object point list id,X,Y,Z[,sigma]")
    p.add_argument("--type", default="similarity", choices=["similarity", "affine9"])
    p.add_argument("--check", help="comma-separated ids used as check points")
    p = add("epipolar", cmd_epipolar, "fundamental matrix and normal-case (epipolar) images of a pair")
    p.add_argument("project")
    p.add_argument("--left", required=True)
    p.add_argument("--right", required=True)
    p.add_argument("--robust", action="store_true", help="RANSAC when F comes from points")
    p.add_argument("--out", help="write the two normal-case images (PNG) here")
    p.add_argument("--image-dir", help="folder of the photos (default PROJECT/images)")
    p.add_argument("--resampling", default="bilinear", choices=["nearest", "bilinear", "bicubic"])
    p = add("block", cmd_block, "block adjustment by independent models")
    p.add_argument("models", help="folder of model files <model>.csv with id,x,y,z (projection centres as PC:<image>)")
    p.add_argument("control", help="control point list id,X,Y,Z[,sigma]")
    p.add_argument("--method", default="spatial", choices=["planimetric", "height", "iterate", "spatial"])
    p.add_argument("--sigma", type=float, default=1.0, help="σ of the model coordinates (object units)")
    p = add("measure", cmd_measure, "predict a point in every oriented photo and refine it (LSM / circular target)")
    p.add_argument("project")
    p.add_argument("--point", required=True)
    p.add_argument("--reference", help="image whose measurement is the LSM template")
    p.add_argument("--method", default="lsm", choices=["lsm", "circle"])
    p.add_argument("--image-dir", help="folder of the photos (default PROJECT/images)")
    p.add_argument("--half-size", type=int, default=12, help="LSM window half size [px]")
    p.add_argument("--r-min", type=float, default=4.0, help="circular target: minimum radius [px]")
    p.add_argument("--r-max", type=float, default=40.0, help="circular target: maximum radius [px]")
    p.add_argument("--max-move", type=float, default=6.0, help="largest accepted shift from the prediction [px]")
    p.add_argument("--out", help="write the project with the new measurements here")
    p = add("sfm", cmd_sfm, "structure from motion (pycolmap) + bundle adjustment [+ georeferencing to GCPs]")
    p.add_argument("images", help="folder of photos")
    p.add_argument("--out", required=True, help="project folder to write")
    p.add_argument("--gcp", help="ODM/OpenSfM gcp_list.txt")
    p.add_argument("--check", help="comma-separated GCP names used as check points")
    p.add_argument("--gcp-sigma", type=float, default=0.01, help="σ of the GCP coordinates [m]")
    p.add_argument("--gps", action="store_true", help="without --gcp: georeference to the photos' EXIF GPS")
    p.add_argument("--geo", help="without --gcp: georeference to the camera positions of an ODM geo.txt")
    p.add_argument("--max-size", type=int, default=3000, help="largest image side for SIFT")
    p.add_argument("--matcher", default="exhaustive", choices=["exhaustive", "sequential"])
    p.add_argument("--self-calibrate", default="f,k1", help="IO parameters estimated by our bundle")
    p.add_argument("--verbose", action="store_true", help="show COLMAP's log lines")
    p = add("plan", cmd_plan, "flight planning: heights, bases, strips, photo centres, accuracy")
    p.add_argument("--f-mm", type=float, required=True)
    p.add_argument("--width-px", type=int, required=True)
    p.add_argument("--height-px", type=int, required=True)
    p.add_argument("--pixel-um", type=float, required=True)
    p.add_argument("--area", required=True, help="X1,Y1,X2,Y2 rectangle or polygon X1,Y1,…")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--gsd", type=float, help="ground sample distance [m]")
    g.add_argument("--scale", help="photo scale, e.g. 1:10000")
    p.add_argument("--p", type=float, default=0.6, help="forward overlap")
    p.add_argument("--q", type=float, default=0.3, help="side overlap")
    p.add_argument("--speed", type=float, default=None, help="ground speed [m/s]")
    p.add_argument("--image-motion-px", type=float, default=None, help="allowed image motion [px]")
    p.add_argument("--terrain", type=float, default=0.0, help="mean terrain height [m]")
    p.add_argument("--direction", type=float, default=0.0, help="flight direction [deg from X]")
    p.add_argument("--out", help="write the photo centres as images.csv here")
    p = add("interior", cmd_interior, "fiducial-mark interior orientation")
    p.add_argument("fiducials", help="CSV: name, measured_x, measured_y, calibrated_x_mm, calibrated_y_mm")
    p.add_argument("--model", default="affine", choices=["similarity", "affine", "projective"])
    # commands of the surface / orthophoto / report modules: each engine/cli_<area>.py defines
    # add_commands(add), where add(name, fn, help) -> argparse parser (as above)
    for name in _EXTENSION_MODULES:
        try:
            mod = importlib.import_module(f"{__package__}.{name}")
        except ModuleNotFoundError as e:  # not written yet
            if e.name == f"{__package__}.{name}":
                continue
            raise
        mod.add_commands(add)
    return ap


_EXTENSION_MODULES = ("dense", "mesh", "ortho", "report")


def main(argv=None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        result = a.func(a)
        if a.json:
            write_json(a.json, result)
    except InputError as e:
        print(f"pglab: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except DegenerateGeometryError as e:
        print(f"pglab: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_GEOMETRY
    except FileNotFoundError as e:
        print(f"pglab: error: {e.filename}: file not found", file=sys.stderr)
        return EXIT_INPUT
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
