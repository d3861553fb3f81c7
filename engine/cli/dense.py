"""``pglab dense``: dense point cloud (and optional DSM/DTM) of an oriented project.

Loaded by :mod:`engine.cli.app` through ``add_commands(add)``.  Writes into ``--out`` (default
``PROJECT/dense``)::

    fused.ply            the fused cloud (xyz, normals, rgb, n_views, sigma) via engine.io.ply
    depth/<name>.npz     per-image depth map (depth, sigma, R, X0, scaled camera, scale); <name> is the
                         image id made a safe file name (engine.io.names.safe_name)
    summary.json         pairs, per-stage seconds, counts, options, ``usage`` (time and peak memory of the
                         dense and DSM stages, engine.progress.StageMeter)

and, with ``--dsm OUT.tif --gsd R``, a DSM GeoTIFF (``--dtm OUT.tif``: the ground-filtered DTM
too) via engine.io.raster.write_geotiff.  Progress lines go to stderr.
"""
from __future__ import annotations

import io
import os
import sys
import time

import numpy as np

from ..errors import InputError
from ._common import (POSITIVE, POSITIVE_INT, add_in_place_argument, guard_outputs, guard_photo_folders, integer,
                      real_list, stage_error)

__all__ = ["add_commands", "cmd_dense", "surface_options"]


def add_profile_argument(p) -> None:
    """``--profile draft|standard|high`` of the surface commands (engine.workflows.surface.PROFILES)."""
    from ..workflows.surface import DEFAULT_PROFILE, Profile
    from ..options import choices
    p.add_argument("--profile", default=str(DEFAULT_PROFILE), choices=choices(Profile),
                   help="quality profile of the settings not given (docs/mesh_texture.md)")


def add_masks_argument(p) -> None:
    """``--masks none|files|auto`` of ``pglab dense`` and ``pglab texture`` (SurfaceOptions.masks)."""
    from ..io.masks import MaskMode
    from ..options import choices, option_default
    from ..surface.masks import MaskOptions
    p.add_argument("--masks", default=str(option_default(MaskOptions, "mode")), choices=choices(MaskMode),
                   help="background masks: none, files (the photos' <photo>.mask.png where present), "
                        "auto (those files, else automatic masks of a uniform or dark background)")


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
    p.add_argument("--out", help="output folder (default PROJECT/dense; a non-empty one needs --overwrite)")
    add_in_place_argument(p)
    add_profile_argument(p)
    add_masks_argument(p)
    p.add_argument("--max-size", type=integer(32, 100_000), default=None,
                   help=profile_help("dense_image_size", " px"))
    p.add_argument("--pairs-per-image", type=integer(1, 100), default=None, help=profile_help("pairs_per_image"))
    p.add_argument("--min-views", type=integer(1, 1000), default=d.min_views,
                   help="depth maps that must agree on a point")
    p.add_argument("--depth-tolerance", type=POSITIVE, default=d.depth_tolerance,
                   help="relative depth agreement in the fusion, > 0")
    p.add_argument("--depth-range", type=real_list(2, 0, lo_open=True, increasing=True),
                   help="D_MIN,D_MAX search depth range instead of the sparse points (0 < D_MIN < D_MAX)")
    p.add_argument("--block-size", type=integer(1, 255), default=d.block_size, help="SGBM block size [px], odd")
    p.add_argument("--mode", default=str(d.sgbm_mode), choices=choices(SGBMMode),
                   help="OpenCV StereoSGBM mode")
    p.add_argument("--refine", default=str(d.refine), choices=choices(Refine), help="subpixel refinement")
    p.add_argument("--no-lr-check", action="store_true", help="skip the left–right consistency check")
    p.add_argument("--voxel", type=POSITIVE, default=d.voxel_size,
                   help="voxel down-sampling of the fused cloud [object units], > 0")
    p.add_argument("--max-pixels", type=POSITIVE_INT, default=d.max_pixels,
                   help=f"largest depth map [pixels]; a larger one is refused before matching (default {d.max_pixels})")
    p.add_argument("--no-depth-maps", action="store_true", help="do not write depth/<image>.npz")
    p.add_argument("--dsm", help="also write a DSM GeoTIFF here (needs --gsd)")
    p.add_argument("--dtm", help="also write a ground-filtered DTM GeoTIFF here (needs --gsd)")
    p.add_argument("--gsd", type=POSITIVE, help="DSM/DTM cell size [object units]")
    p.add_argument("--max-cells", type=POSITIVE_INT, default=dsm.max_cells,
                   help=f"largest DSM/DTM grid [cells]; a larger one is refused before it is made "
                        f"(default {dsm.max_cells})")
    p.add_argument("--dsm-stat", default=str(dsm.stat), choices=choices(CellStat),
                   help="height of a DSM cell from its points")
    p.add_argument("--max-window", type=POSITIVE, default=dsm.ground.max_window_m,
                   help="DTM filter: largest object size [m]")
    p.add_argument("--epsg", type=integer(1, 999_999), default=None, help="CRS of the DSM/DTM GeoTIFF")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


#: options field → the flag of ``pglab dense`` (for error messages; default ``--<field>``)
_FLAGS = {"max_image_size": "--max-size", "dense_image_size": "--max-size", "pairs_per_image": "--pairs-per-image",
          "min_views": "--min-views", "depth_tolerance": "--depth-tolerance", "depth_range": "--depth-range",
          "block_size": "--block-size", "sgbm_mode": "--mode", "refine": "--refine", "voxel_size": "--voxel",
          "max_pixels": "--max-pixels", "gsd_m": "--gsd", "stat": "--dsm-stat", "max_window_m": "--max-window",
          "epsg": "--epsg", "max_cells": "--max-cells", "profile": "--profile", "mode": "--masks"}


def surface_options(a):
    """The :class:`~engine.workflows.surface.SurfaceOptions` of ``pglab dense``'s arguments (the
    profile's settings where a flag is not given); a bad value names the command-line option."""
    from ..workflows.surface import SurfaceOptions
    try:
        opt = SurfaceOptions.from_profile(a.profile, dense_image_size=a.max_size, pairs_per_image=a.pairs_per_image)
        d = opt.dense
        d.min_views, d.depth_tolerance, d.depth_range, d.block_size = \
            a.min_views, a.depth_tolerance, a.depth_range, a.block_size
        d.sgbm_mode, d.refine, d.lr_check, d.voxel_size = a.mode, a.refine, not a.no_lr_check, a.voxel
        d.max_pixels = a.max_pixels
        opt.masks.mode = a.masks
        opt.validate()
    except InputError as e:
        raise stage_error(e, _FLAGS) from None
    return opt


def dsm_options(a):
    """The :class:`~engine.workflows.surface.DSMOptions` of ``pglab dense --dsm/--dtm`` (None
    without them); a bad value names the command-line option."""
    from dataclasses import replace

    from ..workflows.surface import DSMOptions
    if not (a.dsm or a.dtm):
        return None
    opt = DSMOptions(gsd_m=a.gsd, stat=a.dsm_stat, epsg=a.epsg, max_cells=a.max_cells)
    opt.ground = replace(opt.ground, max_window_m=a.max_window)
    try:
        return opt.validate()
    except InputError as e:
        raise stage_error(e, _FLAGS) from None


def _raster_files(path) -> list:
    """A GeoTIFF and the side files :func:`engine.io.raster.write_geotiff` writes beside it."""
    if not path:
        return []
    stem = os.path.splitext(path)[0]
    return [path, stem + ".tfw", stem + ".prj"]


def cmd_dense(a):
    from ..io.atomic import write_files_atomically
    from ..io.names import output_path, safe_names
    from ..io.project_csv import read_project
    from ..io.jsonio import dumps
    from ..workflows.photos import Photos
    from ..workflows.surface import dense_stage, dsm_stage

    dsm_opt = dsm_options(a)  # checked before the long work
    opt = surface_options(a)
    out = a.out or os.path.join(a.project, "dense")
    outs = [(f, "--dsm") for f in _raster_files(a.dsm)] + [(f, "--dtm") for f in _raster_files(a.dtm)]
    guard_outputs(a, folders=[(out, "--out")], files=outs, inputs=[a.project, a.image_dir])
    p = read_project(a.project)
    guard_photo_folders(a, p, out)
    names = safe_names([i for i, im in p.images.items() if im.oriented], "image")  # collisions before the work
    try:  # the sizes before the work: depth maps; the DSM over the sparse points (again over the cloud later)
        opt.dense.check_size(p.camera_of(i) for i, im in p.images.items() if im.oriented)
        sparse = [pt.XYZ for pt in p.points.values() if pt.XYZ is not None and np.all(np.isfinite(pt.XYZ))]
        if dsm_opt is not None and sparse:
            dsm_opt.check_size(np.array(sparse, float))
    except InputError as e:
        raise stage_error(e, _FLAGS) from None
    photos = Photos(p, a.image_dir)
    t_start = time.perf_counter()

    def progress(frac, msg):
        if not a.quiet:
            print(f"[{100 * frac:5.1f}%] {msg}", file=sys.stderr, flush=True)
        return True

    usage = {}
    res = dense_stage(p, photos, opt, progress=progress, usage=usage)
    files = {}
    cloud = res.cloud
    ply_path = output_path(out, "fused.ply")
    from ..io.ply import write_ply

    t_w = time.perf_counter()
    write_ply(ply_path, cloud)
    written = [ply_path]
    if not a.no_depth_maps:
        for iid, dm in res.depth_maps.items():
            buf = io.BytesIO()
            np.savez_compressed(buf, **dm.to_npz_dict())
            name = names.get(iid) or safe_names([iid], "image")[iid]
            files[output_path(out, "depth", name + ".npz")] = buf.getvalue()
    summary = res.to_dict()
    summary["usage"] = {"dense": usage}
    if dsm_opt is not None:
        try:
            d = dsm_stage(cloud, dsm_opt, a.dsm, a.dtm)
        except InputError as e:
            raise stage_error(e, _FLAGS) from None
        dd = d.to_dict()
        summary["usage"].update(dd.pop("usage"))
        summary.update(dd)
        written += d.files
    summary["stats"]["seconds"]["writing"] = time.perf_counter() - t_w
    summary["stats"]["seconds"]["command"] = time.perf_counter() - t_start
    summary["output"] = out
    summary["depth_map_files"] = {iid: name + ".npz" for iid, name in names.items() if iid in res.depth_maps}
    files[output_path(out, "summary.json")] = dumps(summary, indent=1, strict=True)
    written += write_files_atomically(files)
    s = res.stats
    print(f"dense: {len(cloud)} points from {len(res.depth_maps)} depth maps, "
          f"{sum(1 for c in res.pairs if c.selected)} pairs, {s['seconds']['total']:.1f} s "
          f"(matching {s['seconds']['matching']:.1f} s, fusion {s['seconds']['fusion']:.1f} s)")
    print(f"wrote {ply_path}")
    summary["written"] = written
    return summary
