"""``pglab transform2d``, ``transform3d`` and ``interior``: transformations between point lists and fiducial interior orientation."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._common import fmt_sigma0, table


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
    print(f"sigma0 = {fmt_sigma0(t.sigma0)}   redundancy = {t.redundancy}")
    print(table([[r["id"], r["vx"], r["vy"], r["v"]] for r in t.residual_table(ids)], ["point", "vx", "vy", "|v|"], ".4f"))
    d["residual_table"] = t.residual_table(ids)
    return d


def cmd_transform3d(a):
    from ..geometry.transform3d import fit_transform3d
    ids, src, dst, w = _read_pair(a.source, a.target, 3)
    t = fit_transform3d(a.type, src, dst, weights=w)
    d = t.to_dict()
    print(f"3D {a.type} transformation from {len(ids)} points")
    std = t.std if getattr(t, "std", None) is not None else [None] * len(t.params)
    print(table([[n, v, s] for n, v, s in zip(t.param_names, t.params, std)], ["parameter", "value", "std"], ".8g"))
    print(f"sigma0 = {fmt_sigma0(t.sigma0)}   redundancy = {t.redundancy}")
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
    print(f"sigma0 = {fmt_sigma0(t.sigma0)} px   redundancy = {t.redundancy}")
    rt = t.residual_table(names)
    print(table([[r["id"], r["vx"], r["vy"]] for r in rt], ["mark", "vx [px]", "vy [px]"], ".3f"))
    return d


def add_commands(add) -> None:
    from ..geometry.transform2d import KINDS
    from ..geometry.transform3d import KINDS as KINDS3D
    from ..options import param_default
    from ..orientation.interior import FIDUCIAL_MODELS, fit_fiducials
    p = add("transform2d", cmd_transform2d, "2D transformation between two point lists")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--type", default="affine", choices=KINDS)  # the command's choice (fit_transform2d has none)
    p = add("transform3d", cmd_transform3d, "3D transformation between two point lists")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--type", default="similarity", choices=KINDS3D)  # the command's choice (fit_transform3d has none)
    p = add("interior", cmd_interior, "fiducial-mark interior orientation")
    p.add_argument("fiducials", help="CSV: name, measured_x, measured_y, calibrated_x_mm, calibrated_y_mm")
    p.add_argument("--model", default=param_default(fit_fiducials, "model"), choices=FIDUCIAL_MODELS)
