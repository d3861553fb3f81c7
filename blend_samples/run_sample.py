"""The main job on the embedded sample (``make sample``).

Until the full pipeline (SfM → bundle → dense → mesh → texture → ortho) exists, this runs
everything that exists end to end on ``blend_samples/tombstone_targets``:

1. read the project folder (cameras, images without orientation, targets, measurements);
2. DLT of every image (raw pixels: shows what a 11-parameter calibration gives);
3. space resection of every image from its control targets (automatic initial values);
4. bundle adjustment of all photos together (calibrated camera held) with data snooping;
5. n-ray intersection of every target; check-point errors against the surveyed coordinates;
6. accuracy against the generator's truth (camera positions and attitudes, check points);
7. writes ``OUT/project`` (the oriented project folder), ``OUT/result.json``,
   ``OUT/summary.txt`` and, with the ``bpy`` module, ``OUT/sample.blend`` built by the
   add-on's ``pglab.import_project`` operator (cameras and targets in Blender).

Usage: ``python blend_samples/run_sample.py [--project DIR] [--out DIR] [--no-blend]``.
Exit code 0 when every accuracy bound holds, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from engine.cli._common import table, write_json
from engine.adjustment.bundle import BundleOptions, bundle_adjust
from engine.orientation.dlt import dlt
from engine.errors import DegenerateGeometryError
from engine.geometry.intersection import intersect_project
from engine.io.project_csv import read_project, write_project
from engine.orientation.resection import resect_image
from engine.geometry.rotation import matrix_from_opk, rotvec_from_matrix

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

#: accuracy bounds the sample must meet (stated here, checked at the end and by the tests)
BOUNDS = {"camera_position_rmse_m": 0.002, "camera_angle_max_deg": 0.05, "check_rmse_m": 0.0005}


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(project_dir: str, out: str, make_blend: bool = True) -> dict:
    t0 = time.time()
    p = read_project(project_dir)
    truth_path = os.path.join(project_dir, "truth.json")
    truth = json.load(open(truth_path)) if os.path.exists(truth_path) else None
    log(f"project {project_dir}: {p.summary()}")

    # 2. DLT per image (raw pixels relative to the image centre, y up)
    dlt_rows, dlt_out = [], {}
    for iid in p.images:
        cam = p.camera_of(iid)
        ids, uv, XYZ = p.image_points(iid, ("control", "check"))
        try:
            xy = np.column_stack([uv[:, 0] - cam.width / 2, cam.height / 2 - uv[:, 1]])
            r = dlt(xy, XYZ, ids=ids)
        except DegenerateGeometryError as e:
            log(f"DLT {iid}: {e}")
            continue
        d = r.decomposition
        dlt_out[iid] = r.to_dict()
        dlt_rows.append([iid, len(ids), d.f, cam.width / 2 + d.x0, cam.height / 2 - d.y0, r.sigma0])
    log("DLT per image (control + check targets, distortion not modelled):\n" +
        table(dlt_rows, ["image", "pts", "f [px]", "cx [px]", "cy [px]", "sigma0 [px]"], ".2f"))

    # 3. resection
    res_rows, res_out = [], {}
    for iid, img in p.images.items():
        r = resect_image(p, iid)
        img.X0, img.opk = r.X0, r.opk
        res_out[iid] = r.to_dict()
        res_rows.append([iid, len(r.residuals), r.initial_method, *r.X0, *np.degrees(r.opk), r.sigma0])
    log("Space resection from control targets:\n" +
        table(res_rows, ["image", "pts", "start", "X0", "Y0", "Z0", "omega", "phi", "kappa", "sigma0"], ".4f"))

    # 4. bundle adjustment (control weighted by its σ, check points only intersected afterwards),
    #    starting from the resections.  The sample camera is calibrated (cameras.csv), so its IO
    #    is held: with 6 photos and 10 targets a full self-calibration is too weak (f-Z0 and
    #    cx-p2 correlations > 0.9) and would degrade the orientation — pglab adjust
    #    --self-calibrate shows it.
    bundle = bundle_adjust(p, BundleOptions(snoop=True))
    cam = next(iter(bundle.cameras.values()))
    log(f"Bundle adjustment: sigma0 {bundle.sigma0:.3f}, redundancy {bundle.redundancy}, {bundle.iterations} "
        f"iterations; camera f {cam['f']:.2f} px (calibrated, held); suspected blunders: {len(bundle.blunders)}")

    # 5. intersection of every target with the adjusted orientation
    inter = intersect_project(p)
    rows, check_err = [], []
    for pid, r in inter.items():
        pt = p.points[pid]
        diff = r.XYZ - pt.XYZ
        if pt.role == "check":
            check_err.append(diff)
        rows.append([pid, pt.role, len(r.residuals), *(diff * 1000), *(r.std * 1000)])
    log("Intersection (difference to surveyed coordinates, mm):\n" +
        table(rows, ["point", "role", "rays", "dX", "dY", "dZ", "sX", "sY", "sZ"], ".2f"))
    check_err = np.array(check_err).reshape(-1, 3)
    check_rmse = np.sqrt(np.mean(check_err ** 2, axis=0)) if len(check_err) else np.full(3, np.nan)

    summary = {"project": os.path.abspath(project_dir), "counts": p.summary(),
               "check_rmse_m": check_rmse.tolist(), "check_rmse_total_m": float(np.sqrt(np.sum(check_rmse ** 2)))}
    if truth is not None:
        dpos, dang = [], []
        for iid, img in p.images.items():
            t = truth["images"][iid]
            dpos.append(img.X0 - np.array(t["X0"]))
            Rt = matrix_from_opk(*np.radians(t["opk_deg"]))
            dang.append(np.degrees(np.linalg.norm(rotvec_from_matrix(img.R().T @ Rt))))
        dpos = np.array(dpos)
        summary["camera_position_rmse_m"] = float(np.sqrt(np.mean(np.sum(dpos ** 2, axis=1))))
        summary["camera_angle_max_deg"] = float(np.max(dang))
        summary["camera_position_rmse_xyz_m"] = np.sqrt(np.mean(dpos ** 2, axis=0)).tolist()
    checks = {k: (summary.get(k if k != "check_rmse_m" else "check_rmse_total_m"), v) for k, v in BOUNDS.items()}
    summary["bounds"] = {k: {"value": val, "bound": b, "ok": (val is not None and val <= b)} for k, (val, b) in checks.items()}
    summary["ok"] = all(v["ok"] for v in summary["bounds"].values())

    os.makedirs(out, exist_ok=True)
    write_project(p, os.path.join(out, "project"))
    write_json(os.path.join(out, "result.json"), {"summary": summary, "dlt": dlt_out, "resection": res_out,
                                                  "bundle": bundle.to_dict(),
                                                  "intersection": {k: v.to_dict() for k, v in inter.items()}})
    if make_blend:
        summary["blend"] = build_blend(os.path.join(out, "project"), os.path.join(out, "sample.blend"))
    lines = ["Photogrammetry Lab — embedded sample (tombstone with signalised targets)",
             f"images oriented by resection then bundle adjustment: {len(res_out)}/{len(p.images)}; "
             f"bundle sigma0 {bundle.sigma0:.3f}, redundancy {bundle.redundancy}",
             f"check points intersected: {len(check_err)}",
             "check-point RMSE [mm]: X %.3f  Y %.3f  Z %.3f" % tuple(check_rmse * 1000)]
    if truth is not None:
        lines.append(f"camera position RMSE vs truth [mm]: {summary['camera_position_rmse_m'] * 1000:.3f}")
        lines.append(f"largest camera attitude error vs truth [deg]: {summary['camera_angle_max_deg']:.4f}")
    for k, v in summary["bounds"].items():
        lines.append(f"  {'OK  ' if v['ok'] else 'FAIL'} {k} = {v['value']:.6g} (bound {v['bound']})")
    if summary.get("blend"):
        lines.append(f"Blender scene: {summary['blend']}")
    lines.append(f"outputs in {os.path.abspath(out)}  ({time.time() - t0:.1f} s)")
    text = "\n".join(lines)
    with open(os.path.join(out, "summary.txt"), "w") as fh:
        fh.write(text + "\n")
    print(text)
    return summary


def build_blend(project_folder: str, blend_path: str):
    """Build a .blend with the oriented cameras and targets through the add-on (pip bpy)."""
    try:
        import bpy
        import addon_utils
    except ImportError:
        log("bpy not available: skipping the .blend")
        return None

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.use_preferences_save = False
    addon_utils.enable("addon", default_set=True)
    res = bpy.ops.pglab.import_project(directory=os.path.abspath(project_folder))
    if res != {"FINISHED"}:
        raise RuntimeError(f"pglab.import_project returned {res}")
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(blend_path))
    addon_utils.disable("addon", default_set=True)
    log(f"saved {blend_path}")
    return os.path.abspath(blend_path)


def main(argv=None) -> int:
    if argv is None and "--" in sys.argv:  # blender --background --python run_sample.py -- ARGS
        argv = sys.argv[sys.argv.index("--") + 1:]
    ap = argparse.ArgumentParser(description="run the main job on the embedded sample")
    ap.add_argument("--project", default=os.path.join(HERE, "tombstone_targets"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "sample"))
    ap.add_argument("--no-blend", action="store_true")
    a = ap.parse_args(argv)
    s = run(a.project, a.out, make_blend=not a.no_blend)
    return 0 if s["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
