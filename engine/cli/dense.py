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

__all__ = ["add_commands", "cmd_dense"]


def add_commands(add) -> None:
    p = add("dense", cmd_dense, "dense matching (SGM on epipolar pairs) + depth-map fusion → fused.ply [+ DSM]")
    p.add_argument("project")
    p.add_argument("--image-dir", help="folder of the photos (default PROJECT/images)")
    p.add_argument("--out", help="output folder (default PROJECT/dense)")
    p.add_argument("--max-size", type=int, default=1600, help="longest image side used for matching [px]")
    p.add_argument("--pairs-per-image", type=int, default=2)
    p.add_argument("--min-views", type=int, default=2, help="depth maps that must agree on a point")
    p.add_argument("--depth-tolerance", type=float, default=0.01, help="relative depth agreement in the fusion")
    p.add_argument("--depth-range", help="D_MIN,D_MAX search depth range instead of the sparse points")
    p.add_argument("--block-size", type=int, default=5)
    p.add_argument("--mode", default="sgbm", choices=["sgbm", "hh", "3way"], help="OpenCV StereoSGBM mode")
    p.add_argument("--refine", default="none", choices=["none", "ncc"], help="subpixel refinement")
    p.add_argument("--no-lr-check", action="store_true", help="skip the left–right consistency check")
    p.add_argument("--voxel", type=float, default=None, help="voxel down-sampling of the fused cloud")
    p.add_argument("--no-depth-maps", action="store_true", help="do not write depth/<image>.npz")
    p.add_argument("--dsm", help="also write a DSM GeoTIFF here (needs --gsd)")
    p.add_argument("--dtm", help="also write a ground-filtered DTM GeoTIFF here (needs --gsd)")
    p.add_argument("--gsd", type=float, help="DSM/DTM cell size [object units]")
    p.add_argument("--dsm-stat", default="max", choices=["max", "median", "mean", "min"])
    p.add_argument("--max-window", type=float, default=40.0, help="DTM filter: largest object size [m]")
    p.add_argument("--epsg", type=int, default=None, help="CRS of the DSM/DTM GeoTIFF")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _read_photo(path):
    from ..io.raster import read_image

    return read_image(path)


def cmd_dense(a):
    from ..surface.dense import DenseOptions, dense_reconstruct
    from ..io.atomic import write_files_atomically
    from ..io.project_csv import read_project

    p = read_project(a.project)
    img_dir = a.image_dir or os.path.join(a.project, "images")
    out = a.out or os.path.join(a.project, "dense")
    if (a.dsm or a.dtm) and not (a.gsd and a.gsd > 0):
        raise InputError("<command line>", None, "--gsd", "--dsm/--dtm need a positive --gsd")
    depth_range = None
    if a.depth_range:
        try:
            depth_range = tuple(float(v) for v in a.depth_range.split(","))
            assert len(depth_range) == 2 and min(depth_range) > 0
        except (ValueError, AssertionError):
            raise InputError("<command line>", None, "--depth-range",
                             f"expected D_MIN,D_MAX > 0, got {a.depth_range!r}")
    opt = DenseOptions(max_image_size=a.max_size, pairs_per_image=a.pairs_per_image, min_views=a.min_views,
                       depth_tolerance=a.depth_tolerance, depth_range=depth_range, block_size=a.block_size,
                       sgbm_mode=a.mode, refine=a.refine, lr_check=not a.no_lr_check, voxel_size=a.voxel)
    try:
        opt.validate()
    except ValueError as e:
        raise InputError("<command line>", None, "options", str(e))
    images_csv = os.path.join(a.project, "images.csv")

    def load(iid):
        img = p.images[iid]
        path = os.path.join(img_dir, img.file or f"{iid}.jpg")
        if not os.path.exists(path):
            raise InputError(images_csv, None, "file", f"image file not found: {path}")
        return _read_photo(path)

    t_start = time.perf_counter()

    def progress(frac, msg):
        if not a.quiet:
            print(f"[{100 * frac:5.1f}%] {msg}", file=sys.stderr, flush=True)
        return True

    res = dense_reconstruct(p, load, opt, progress=progress)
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
    if a.dsm or a.dtm:
        from ..surface.dsm import GroundFilterOptions, dsm_from_cloud, dtm_from_dsm
        from ..io.raster import write_geotiff
        dsm = dsm_from_cloud(cloud, a.gsd, stat=a.dsm_stat)
        summary["dsm"] = {"path": a.dsm, "shape": list(dsm.z.shape), "gsd": a.gsd, "x_min": dsm.x_min,
                          "y_max": dsm.y_max, "valid_fraction": float(np.isfinite(dsm.z).mean())}
        if a.dsm:
            written += write_geotiff(a.dsm, dsm.z.astype(np.float32), dsm.x_min, dsm.y_max, dsm.dx, dsm.dy,
                                     epsg=a.epsg, nodata=float("nan"))
        if a.dtm:
            g = dtm_from_dsm(dsm, GroundFilterOptions(max_window_m=a.max_window))
            summary["dtm"] = {"path": a.dtm, **g.to_dict()}
            written += write_geotiff(a.dtm, g.dtm.z.astype(np.float32), dsm.x_min, dsm.y_max, dsm.dx, dsm.dy,
                                     epsg=a.epsg, nodata=float("nan"))
    summary["stats"]["seconds"]["writing"] = time.perf_counter() - t_w
    summary["stats"]["seconds"]["command"] = time.perf_counter() - t_start
    summary["output"] = out
    files[os.path.join(out, "summary.json")] = json.dumps(summary, indent=1, default=_json_default)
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


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
