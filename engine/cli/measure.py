"""``pglab measure``: a point predicted in every oriented photo and refined (LSM / circular target)."""
from __future__ import annotations

import os

from ..errors import InputError
from ._common import given, load_project, table


def cmd_measure(a):
    from ..measurement.measure import measure_point
    from ..options import param_default
    from ..workflows.photos import Photos
    p = load_project(a.project)
    photos = Photos(p, a.image_dir)
    if a.point not in p.points and not p.observations_of_point(a.point):
        raise InputError(os.path.join(a.project, "points.csv"), None, "point", f"unknown point '{a.point}'")
    kw = given(method=a.method, half_size=a.half_size, max_move_px=a.max_move)
    if a.r_min is not None or a.r_max is not None:
        r_min, r_max = param_default(measure_point, "radius_px_range")
        kw["radius_px_range"] = (r_min if a.r_min is None else a.r_min, r_max if a.r_max is None else a.r_max)
    r = measure_point(p, a.point, photos.grey, reference=a.reference, **kw)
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


def add_commands(add) -> None:
    p = add("measure", cmd_measure, "predict a point in every oriented photo and refine it (LSM / circular target)")
    p.add_argument("project")
    p.add_argument("--point", required=True)
    p.add_argument("--reference", help="image whose measurement is the LSM template")
    # default None = measure_point's own (engine.measurement.measure.measure_point), written there once
    p.add_argument("--method", default=None, choices=["lsm", "circle"], help="default: measure_point's (lsm)")
    p.add_argument("--image-dir", help="photo folder tried first (default: where images.csv says)")
    p.add_argument("--half-size", type=int, default=None, help="LSM window half size [px]")
    p.add_argument("--r-min", type=float, default=None, help="circular target: minimum radius [px]")
    p.add_argument("--r-max", type=float, default=None, help="circular target: maximum radius [px]")
    p.add_argument("--max-move", type=float, default=None, help="largest accepted shift from the prediction [px]")
    p.add_argument("--out", help="write the project with the new measurements here")
