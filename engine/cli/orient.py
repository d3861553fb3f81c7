"""``pglab resection``, ``dlt``, ``intersect``, ``relative``, ``model``, ``absolute`` and ``block``: orientation of single images, pairs and models."""
from __future__ import annotations

import math
import os
import sys

import numpy as np

from ..errors import DegenerateGeometryError, InputError
from ._common import (fmt_sigma0, given, guard_outputs, id_list, load_project, require_image, require_pair,
                      real, table, text)
from .transforms import _read_pair


def _roles(value):
    return tuple(value) if isinstance(value, (tuple, list)) else tuple(r.strip() for r in value.split(",") if r.strip())


def _pixel_residual_table(res, cam):
    """The result's image residual rows (pixels, v = computed − observed, u right / v down)."""
    rows = [[r.point, r.vx, r.vy] for r in res.image_residuals]
    hdr = ["point", "vx [px]", "vy [px]"]
    if cam.pixel_size_mm:
        rows = [r_ + [r_[1] * cam.pixel_size_mm * 1000, r_[2] * cam.pixel_size_mm * 1000] for r_ in rows]
        hdr += ["vx [um]", "vy [um]"]
    return table(rows, hdr, ".3f")


def _orient_one(a, method):
    """``orient_project`` of the one image ``--image`` (its EO only: no tie points)."""
    from ..workflows.orient import OrientOptions, orient_project
    p = load_project(a.project)
    require_image(p, a.image, a.project)
    opts = OrientOptions(images=(a.image,), roles=_roles(a.roles), use_initial=not getattr(a, "no_initial", False),
                         intersect_ties=False)
    res = orient_project(p, method, opts)
    return p, res, res.detail.results[a.image]


def cmd_resection(a):
    p, res, r = _orient_one(a, "resection")
    d = r.to_dict()
    d["image"] = a.image
    d["image_residuals"] = [row.to_dict() for row in res.image_residuals]
    print(f"Space resection of image {a.image} ({len(r.residuals)} control points, start: {r.initial_method})")
    sd = d["std"]
    rows = [["X0 [m]", d["X0"][0], sd["X0"]], ["Y0 [m]", d["X0"][1], sd["Y0"]], ["Z0 [m]", d["X0"][2], sd["Z0"]],
            ["omega [deg]", d["omega_deg"], sd["omega_deg"]], ["phi [deg]", d["phi_deg"], sd["phi_deg"]],
            ["kappa [deg]", d["kappa_deg"], sd["kappa_deg"]]]
    print(table(rows, ["parameter", "value", "std"], ".6f"))
    print(f"sigma0 = {fmt_sigma0(r.sigma0)} px   redundancy = {r.redundancy}   iterations = {r.iterations}")
    print(_pixel_residual_table(res, p.camera_of(a.image)))
    return d


def cmd_dlt(a):
    p, res, r = _orient_one(a, "dlt")
    dec = r.decomposition
    d = res.detail.to_dict()["images"][a.image]
    d["image"] = a.image
    d["image_residuals"] = [row.to_dict() for row in res.image_residuals]
    print(f"DLT of image {a.image} ({len(r.ids)} control points, flatness {r.flatness:.3f})")
    rows = [["f [px]", dec.f], ["cx [px]", d["cx_px"]], ["cy [px]", d["cy_px"]], ["lambda", dec.lam], ["m", dec.m],
            ["X0 [m]", dec.X0[0]], ["Y0 [m]", dec.X0[1]], ["Z0 [m]", dec.X0[2]],
            ["omega [deg]", math.degrees(dec.opk[0])], ["phi [deg]", math.degrees(dec.opk[1])],
            ["kappa [deg]", math.degrees(dec.opk[2])]]
    print(table(rows, ["parameter", "value"], ".6f"))
    print(f"sigma0 = {fmt_sigma0(r.sigma0)} px   redundancy = {r.redundancy}")
    print(_pixel_residual_table(res, p.camera_of(a.image)))
    return d


def cmd_intersect(a):
    from ..geometry.intersection import intersect_project
    p = load_project(a.project)
    if a.resect:
        from ..workflows.orient import OrientOptions, orient_project
        res = orient_project(p, "resection", OrientOptions(intersect_ties=False))
        for w in res.warnings:
            iid, _, why = w.partition(": ")
            print(f"image {iid}: not resected ({why})", file=sys.stderr)
    n_or = sum(1 for i in p.images.values() if i.oriented)
    if n_or < 2:
        raise DegenerateGeometryError(f"intersection needs ≥ 2 oriented images, the project has {n_or}")
    ids = list(a.points) if a.points else None
    known = set(p.points) | {o.point for o in p.observations}
    unknown = [i for i in ids or () if i not in known]
    if unknown:
        raise InputError(os.path.join(a.project, "points.csv"), None, "point", f"unknown point(s) {unknown}")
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


def _pair_photo_coords(p, left, right, path):
    """Common points of two images: ids and distortion-free photo coordinates (px) of both."""
    from ..orientation.relative_orientation import pair_photo_coords
    require_pair(p, left, right, path)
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
    print(f"sigma0 = {fmt_sigma0(ro.sigma0)} px   redundancy = {ro.redundancy}   iterations = {ro.iterations}")
    print(table([[i, float(py)] for i, py in zip(ro.ids, ro.y_parallax)], ["point", "p_y [px]"], ".3f"))
    for w in ro.warnings:
        print(f"warning: {w}")
    return d


def cmd_relative(a):
    from ..orientation.relative_orientation import relative_orientation
    p = load_project(a.project)
    ids, xl, xr, fl, fr = _pair_photo_coords(p, a.left, a.right, a.project)
    ro = relative_orientation(xl, xr, fl, fr, method=a.method, bx=a.bx, ids=ids)
    return _print_ro(ro, a.left, a.right)


def cmd_model(a):
    from ..workflows.orient import OrientOptions, orient_project, stereo_model
    guard_outputs(a, files=[(a.model_csv, "--model-csv")], inputs=[a.project])
    p = load_project(a.project)
    require_pair(p, a.left, a.right, a.project)
    if a.absolute:  # the stepwise chain: relative orientation → model → absolute orientation
        res = orient_project(p, "stepwise", OrientOptions(left=a.left, right=a.right, relative_method=a.method,
                                                          bx=a.bx, absolute_kind=a.absolute))
        ro, m = res.detail.relative, res.detail.model
    else:
        ro, m = stereo_model(p, a.left, a.right, a.method, a.bx)
    d = {"relative_orientation": _print_ro(ro, a.left, a.right)}
    print(f"Model of {a.left}-{a.right}: {len(m.ids)} points (model units, bx = {a.bx})")
    print(table([[i, *x, float(py)] for i, x, py in zip(m.ids, m.xyz, m.py)], ["point", "x", "y", "z", "p_y [px]"], ".5f"))
    d["model"] = m.to_dict()
    if a.absolute:
        ao, om = res.detail.absolute, res.detail.oriented
        d["absolute"] = om.to_dict()
        print(f"Absolute orientation ({a.absolute}): {len(ao.control_ids)} control, {len(ao.check_ids)} check points, "
              f"sigma0 = {fmt_sigma0(ao.sigma0)} m, scale {ao.transform.m:.6g}")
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
    check = set(a.check) if a.check else None
    r = absolute_orientation(src, dst, ids=ids, kind=a.type, check_ids=check)
    d = r.to_dict()
    print(f"Absolute orientation ({a.type}) from {len(r.control_ids)} control points, {len(r.check_ids)} check points")
    T = r.transform
    std = T.std if T.std is not None else [None] * len(T.params)
    print(table([[n, v, s_] for n, v, s_ in zip(T.param_names, T.params, std)], ["parameter", "value", "std"], ".8g"))
    print(f"sigma0 = {fmt_sigma0(r.sigma0)}   redundancy = {r.redundancy}")
    for title, rows in (("control residuals [transformed − given]", r.residuals),
                        ("check-point errors [transformed − given]", r.check_errors)):
        if rows:
            print(title)
            print(table([[i, *[float(x) for x in v]] for i, v in rows.items()], ["point", "vX", "vY", "vZ"], ".4f"))
    if r.check_ids:
        print("check RMSE X %s  Y %s  Z %s" % tuple("-" if v is None else f"{v:.4f}" for v in r.rmse_check))
    return d


#: ``pglab block --method`` → the function of :mod:`engine.adjustment.block_models`
_BLOCK_METHODS = {"planimetric": "planimetric_block_adjustment", "height": "height_block_adjustment",
                  "iterate": "iterate_planimetric_height", "spatial": "spatial_block_adjustment"}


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
    fn = getattr(bm, _BLOCK_METHODS[a.method])
    r = fn(models, control, **given(sigma_model=a.sigma))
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


def add_commands(add) -> None:
    from ..options import choices, option_default
    from ..workflows.orient import AbsoluteKind, OrientOptions, RelativeMethod
    roles = ",".join(option_default(OrientOptions, "roles"))
    p = add("resection", cmd_resection, "space resection of one image from control points")
    p.add_argument("project")
    p.add_argument("--image", required=True, type=text)
    p.add_argument("--roles", default=roles, type=id_list, help=f"point roles used as control (default: {roles})")
    p.add_argument("--no-initial", action="store_true", help="ignore the approximate EO in images.csv")
    p = add("dlt", cmd_dlt, "DLT of one image (≥ 6 non-coplanar control points)")
    p.add_argument("project")
    p.add_argument("--image", required=True, type=text)
    p.add_argument("--roles", default=roles, type=id_list)
    p = add("intersect", cmd_intersect, "intersect all points seen in ≥ 2 oriented images")
    p.add_argument("project")
    p.add_argument("--points", type=id_list, help="comma-separated point ids (default: all)")
    p.add_argument("--resect", action="store_true", help="first resect every image from its control")
    for name, fn, hlp in (("relative", cmd_relative, "relative orientation of an image pair (coplanarity)"),
                          ("model", cmd_model, "relative orientation + model coordinates of a pair")):
        p = add(name, fn, hlp)
        p.add_argument("project")
        p.add_argument("--left", required=True, type=text)
        p.add_argument("--right", required=True, type=text)
        p.add_argument("--method", default=str(option_default(OrientOptions, "relative_method")),
                       choices=choices(RelativeMethod))
        p.add_argument("--bx", type=real(1e-9, 1e9), default=option_default(OrientOptions, "bx"),
                       help="fixed base component (model scale), 1e-9 to 1e9")
        if name == "model":
            p.add_argument("--model-csv", help="write id,x,y,z model coordinates here")
            p.add_argument("--absolute", choices=choices(AbsoluteKind),
                           help="then orient the model on the project's control points (stepwise solution)")
    p = add("absolute", cmd_absolute, "absolute orientation of a model to control (7 or 9 parameters)")
    p.add_argument("model", help="model point list id,x,y,z")
    p.add_argument("control", help="object point list id,X,Y,Z[,sigma]")
    p.add_argument("--type", default=str(option_default(OrientOptions, "absolute_kind")), choices=choices(AbsoluteKind))
    p.add_argument("--check", type=id_list, help="comma-separated ids used as check points")
    p = add("block", cmd_block, "block adjustment by independent models")
    p.add_argument("models", help="folder of model files <model>.csv with id,x,y,z (projection centres as PC:<image>)")
    p.add_argument("control", help="control point list id,X,Y,Z[,sigma]")
    p.add_argument("--method", default="spatial", choices=list(_BLOCK_METHODS))
    p.add_argument("--sigma", type=real(1e-9, 1e9), default=None,
                   help="σ of the model coordinates (object units; default: the block adjustment's)")
