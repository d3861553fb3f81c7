"""``pglab epipolar``: fundamental matrix and normal-case (epipolar) images of a pair."""
from __future__ import annotations

import os

import numpy as np

from ..errors import DegenerateGeometryError
from ._common import add_in_place_argument, guard_outputs, guard_photo_folders, load_project, require_pair, table, text


def cmd_epipolar(a):
    from ..io.names import output_path, safe_names
    from ..orientation import epipolar as ep
    guard_outputs(a, folders=[(a.out, "--out")], inputs=[a.project, a.image_dir])
    p = load_project(a.project)
    if a.out:
        guard_photo_folders(a, p, a.out)
    require_pair(p, a.left, a.right, a.project)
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
            from ..workflows.photos import Photos
            photos = Photos(p, a.image_dir)
            photos.paths([a.left, a.right])  # both photos found before anything is written
            names = safe_names([a.left, a.right], "image")
            os.makedirs(a.out, exist_ok=True)
            for which, iid in ((1, a.left), (2, a.right)):
                arr = photos.grey(iid).astype(float)
                out = ep.resample_normal_case(arr, rect, which=which, method=a.resampling)
                out = np.nan_to_num(out, nan=0.0).clip(0, 255).astype(np.uint8)
                dst = output_path(a.out, f"{names[iid]}_normal.png")
                PILImage.fromarray(out).save(dst)
                print(f"wrote {dst}")
    elif a.out:
        raise DegenerateGeometryError("normal-case images need both images oriented (run pglab adjust first)")
    return d


def add_commands(add) -> None:
    from ..options import choices, param_default
    from ..orientation import epipolar as ep
    p = add("epipolar", cmd_epipolar, "fundamental matrix and normal-case (epipolar) images of a pair")
    p.add_argument("project")
    p.add_argument("--left", required=True, type=text)
    p.add_argument("--right", required=True, type=text)
    p.add_argument("--robust", action="store_true", help="RANSAC when F comes from points")
    p.add_argument("--out", help="write the two normal-case images <image>_normal.png here (the ids made safe "
                                 "file names; a non-empty folder needs --overwrite)")
    add_in_place_argument(p)
    p.add_argument("--image-dir", help="photo folder tried first (default: where images.csv says)")
    p.add_argument("--resampling", default=str(param_default(ep.resample_normal_case, "method")),
                   choices=choices(ep.NormalCaseResampling))
