"""``pglab measure``: a point predicted in every oriented photo and refined (LSM / circular target)."""
from __future__ import annotations

import os

from ..errors import InputError
from ._common import POSITIVE, add_in_place_argument, given, guard_outputs, integer, load_project, table, text


def cmd_measure(a):
    from ..measurement.measure import measure_point
    from ..options import param_default
    from ..workflows.photos import Photos
    guard_outputs(a, folders=[(a.out, "--out")], inputs=[a.project], project_out=True)
    p = load_project(a.project)
    photos = Photos(p, a.image_dir)
    if a.point not in p.points and not p.observations_of_point(a.point):
        raise InputError(os.path.join(a.project, "points.csv"), None, "point", f"unknown point '{a.point}'")
    kw = given(method=a.method, half_size=a.half_size, max_move_px=a.max_move)
    if a.r_min is not None or a.r_max is not None:
        r_min, r_max = param_default(measure_point, "radius_px_range")
        kw["radius_px_range"] = (r_min if a.r_min is None else a.r_min, r_max if a.r_max is None else a.r_max)
        if not kw["radius_px_range"][0] < kw["radius_px_range"][1]:
            raise InputError("<command line>", None, "--r-min", f"need --r-min < --r-max, got {kw['radius_px_range']}")
    r = measure_point(p, a.point, photos.grey, reference=a.reference, **kw)
    print(f"Point {a.point}: XYZ {r.XYZ[0]:.4f} {r.XYZ[1]:.4f} {r.XYZ[2]:.4f}; reference {r.reference or '-'}")
    print(table([_row(row) for row in r.rows], ["image", "pred u", "pred v", "u", "v", "ok", "reason"], ".2f"))
    if a.out:
        from ..io.project_csv import write_project
        write_project(p, a.out)
        print(f"{len(r.added)} new measurement(s); project written to {a.out}")
    return r.to_dict()


def _row(row) -> list:
    """One table row of a measurement: image, predicted u v, measured u v, ok, reason."""
    pu, uv = row["predicted_uv"], row["uv"]
    xy = [None if q is None else float(q[k]) for q in (pu, uv) for k in (0, 1)]
    return [row["image"], *xy, "yes" if row["ok"] else "no", row["reason"]]


def add_commands(add) -> None:
    p = add("measure", cmd_measure, "predict a point in every oriented photo and refine it (LSM / circular target)")
    p.add_argument("project")
    p.add_argument("--point", required=True, type=text)
    p.add_argument("--reference", type=text, help="image whose measurement is the LSM template")
    # default None = measure_point's own (engine.measurement.measure.measure_point), written there once
    p.add_argument("--method", default=None, choices=["lsm", "circle"], help="default: measure_point's (lsm)")
    p.add_argument("--image-dir", help="photo folder tried first (default: where images.csv says)")
    p.add_argument("--half-size", type=integer(2, 512), default=None, help="LSM window half size [px], 2 to 512")
    p.add_argument("--r-min", type=POSITIVE, default=None, help="circular target: minimum radius [px]")
    p.add_argument("--r-max", type=POSITIVE, default=None, help="circular target: maximum radius [px]")
    p.add_argument("--max-move", type=POSITIVE, default=None, help="largest accepted shift from the prediction [px]")
    p.add_argument("--out", help="write the project with the new measurements here (not the input folder "
                                 "unless --in-place)")
    add_in_place_argument(p)
