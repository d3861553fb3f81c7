"""``pglab dense``: dense point cloud (and optional DSM/DTM) of an oriented project.

Loaded by :mod:`engine.cli.app` through ``add_commands(add)``.  Writes into ``--out`` (default
``PROJECT/dense``)::

    fused.ply            the fused cloud (xyz, normals, rgb, n_views, sigma) via engine.io.ply
    depth/<image>.npz    per-image depth map (depth, sigma, R, X0, scaled camera, scale)
    summary.json         pairs, per-stage seconds, counts, options

and, with ``--dsm OUT.tif --gsd R``, a DSM GeoTIFF (``--dtm OUT.tif``: the ground-filtered DTM
too) via engine.io.raster.write_geotiff.  Progress lines go to stderr.
"""
from __future__ import annotations

import io
import json
import os
import sys
import time

import numpy as np

from ..errors import InputError

__all__ = ["add_commands", "cmd_dense", "surface_options"]


def add_profile_argument(p) -> None:
    """``--profile draft|standard|high`` of the surface commands (engine.workflows.surface.PROFILES)."""
    from ..workflows.surface import DEFAULT_PROFILE, Profile
    from ..options import choices
    p.add_argument("--profile", default=str(DEFAULT_PROFILE), choices=choices(Profile),
                   help="quality profile of the settings not given (docs/mesh_texture.md)")


def profile_help(name: str, unit: str = "") -> str:
    from ..workflows.surface import PROFILES, SETTINGS
    vals = ", ".join(f"{k} {v[name]}{unit}" for k, v in PROFILES.items() if name in v)
    return f"{SETTINGS[name][2]}; default from --profile ({vals})"


def add_commands(add) -> None:
    from ..surface.dense import DenseOptions, Refine, SGBMMode
    from ..options import choices
    from ..surface.dsm import CellStat
    from ..workflows.surface import DSMOptions
    d = DenseOptions()
    dsm = DSMOptions()
    p = add("dense", cmd_dense, "dense matching (SGM on epipolar pairs) + depth-map fusion → fused.ply [+ DSM]")
    p.add_argument("project")
    p.add_argument("--image-dir", help="photo folder tried first (default: where images.csv says)")
    p.add_argument("--out", help="output folder (default PROJECT/dense)")
    add_profile_argument(p)
    p.add_argument("--max-size", type=int, default=None, help=profile_help("dense_image_size", " px"))
    p.add_argument("--pairs-per-image", type=int, default=None, help=profile_help("pairs_per_image"))
    p.add_argument("--min-views", type=int, default=d.min_views, help="depth maps that must agree on a point")
    p.add_argument("--depth-tolerance", type=float, default=d.depth_tolerance,
                   help="relative depth agreement in the fusion")
    p.add_argument("--depth-range", help="D_MIN,D_MAX search depth range instead of the sparse points")
    p.add_argument("--block-size", type=int, default=d.block_size)
    p.add_argument("--mode", default=str(d.sgbm_mode), choices=choices(SGBMMode),
                   help="OpenCV StereoSGBM mode")
    p.add_argument("--refine", default=str(d.refine), choices=choices(Refine), help="subpixel refinement")
    p.add_argument("--no-lr-check", action="store_true", help="skip the left–right consistency check")
    p.add_argument("--voxel", type=float, default=d.voxel_size, help="voxel down-sampling of the fused cloud")
    p.add_argument("--no-depth-maps", action="store_true", help="do not write depth/<image>.npz")
    p.add_argument("--dsm", help="also write a DSM GeoTIFF here (needs --gsd)")
    p.add_argument("--dtm", help="also write a ground-filtered DTM GeoTIFF here (needs --gsd)")
    p.add_argument("--gsd", type=float, help="DSM/DTM cell size [object units]")
    p.add_argument("--dsm-stat", default=str(dsm.stat), choices=choices(CellStat),
                   help="height of a DSM cell from its points")
    p.add_argument("--max-window", type=float, default=dsm.ground.max_window_m,
                   help="DTM filter: largest object size [m]")
    p.add_argument("--epsg", type=int, default=None, help="CRS of the DSM/DTM GeoTIFF")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def surface_options(a):
    """The :class:`~engine.workflows.surface.SurfaceOptions` of ``pglab dense``'s arguments (the
    profile's settings where a flag is not given)."""
    from ..workflows.surface import SurfaceOptions
    depth_range = None
    if a.depth_range:
        try:
            depth_range = tuple(float(v) for v in a.depth_range.split(","))
            assert len(depth_range) == 2 and min(depth_range) > 0
        except (ValueError, AssertionError):
            raise InputError("<command line>", None, "--depth-range",
                             f"expected D_MIN,D_MAX > 0, got {a.depth_range!r}") from None
    opt = SurfaceOptions.from_profile(a.profile, dense_image_size=a.max_size, pairs_per_image=a.pairs_per_image)
    d = opt.dense
    d.min_views, d.depth_tolerance, d.depth_range, d.block_size = \
        a.min_views, a.depth_tolerance, depth_range, a.block_size
    d.sgbm_mode, d.refine, d.lr_check, d.voxel_size = a.mode, a.refine, not a.no_lr_check, a.voxel
    opt.validate()
    return opt


#: DSMOptions fields → the flags of ``pglab dense``
_DSM_FLAGS = {"gsd_m": "--gsd", "stat": "--dsm-stat", "max_window_m": "--max-window", "epsg": "--epsg"}


def dsm_options(a):
    """The :class:`~engine.workflows.surface.DSMOptions` of ``pglab dense --dsm/--dtm`` (None
    without them); a bad value names the command-line option."""
    from dataclasses import replace

    from ..workflows.surface import DSMOptions
    if not (a.dsm or a.dtm):
        return None
    opt = DSMOptions(gsd_m=a.gsd, stat=a.dsm_stat, epsg=a.epsg)
    opt.ground = replace(opt.ground, max_window_m=a.max_window)
    try:
        return opt.validate()
    except InputError as e:
        raise InputError("<command line>", None, _DSM_FLAGS.get(e.field, e.field), e.problem) from None


def cmd_dense(a):
    from ..io.atomic import write_files_atomically
    from ..io.project_csv import read_project
    from ..workflows.photos import Photos
    from ._common import json_default
    from ..workflows.surface import dense_stage, dsm_stage

    dsm_opt = dsm_options(a)  # checked before the long work
    opt = surface_options(a)
    p = read_project(a.project)
    out = a.out or os.path.join(a.project, "dense")
    photos = Photos(p, a.image_dir)
    t_start = time.perf_counter()

    def progress(frac, msg):
        if not a.quiet:
            print(f"[{100 * frac:5.1f}%] {msg}", file=sys.stderr, flush=True)
        return True

    res = dense_stage(p, photos, opt, progress=progress)
    files = {}
    cloud = res.cloud
    ply_path = os.path.join(out, "fused.ply")
    from ..io.ply import write_ply

    t_w = time.perf_counter()
    write_ply(ply_path, cloud)
    written = [ply_path]
    if not a.no_depth_maps:
        for iid, dm in res.depth_maps.items():
            buf = io.BytesIO()
            np.savez_compressed(buf, **dm.to_npz_dict())
            files[os.path.join(out, "depth", f"{_safe(iid)}.npz")] = buf.getvalue()
    summary = res.to_dict()
    if dsm_opt is not None:
        d = dsm_stage(cloud, dsm_opt, a.dsm, a.dtm)
        summary.update(d.to_dict())
        written += d.files
    summary["stats"]["seconds"]["writing"] = time.perf_counter() - t_w
    summary["stats"]["seconds"]["command"] = time.perf_counter() - t_start
    summary["output"] = out
    files[os.path.join(out, "summary.json")] = json.dumps(summary, indent=1, default=json_default)
    written += write_files_atomically(files)
    s = res.stats
    print(f"dense: {len(cloud)} points from {len(res.depth_maps)} depth maps, "
          f"{sum(1 for c in res.pairs if c.selected)} pairs, {s['seconds']['total']:.1f} s "
          f"(matching {s['seconds']['matching']:.1f} s, fusion {s['seconds']['fusion']:.1f} s)")
    print(f"wrote {ply_path}")
    summary["written"] = written
    return summary


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name))

