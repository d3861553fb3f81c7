"""``pglab ortho`` and ``pglab rectify``: orthophotos, mosaics, plane orthos and photoplans.

::

    pglab ortho PROJECT --dem DEM.tif --gsd R [--resampling nearest|bilinear|bicubic|keys]
                [--images ID,...] [--mosaic] [--true-ortho] [--dsm DSM.tif] [--feather PX]
                [--image-dir PHOTOS] --out DIR      (photos: where images.csv says; --image-dir overrides)
    pglab ortho PROJECT --plane P1,P2,P3 | --plane PLANE.json [--relief RELIEF.tif] --gsd R
                [--scale 50 --dpi 300] --out DIR
    pglab rectify IMAGE CONTROL.csv --gsd R --out OUT.tif [--resampling ...]

``ortho`` writes ``DIR/<image id>_ortho.tif`` per image (the id made a safe file name) (or ``DIR/mosaic.tif`` with a PNG
preview) in the DEM's CRS (GeoKeys copied) with a world file and ``.prj``, no-data outside the
photo.  With ``--plane`` the raster is in the plane frame (``a`` right, ``b`` up, metres; no
CRS). A plane file is JSON ``{"origin": [..], "e1": [..], "e2": [..]}`` or ``{"points": [[..],
..]}`` (best-fit plane, up = +Z).  ``rectify`` reads control points ``id,u,v,X,Y`` and prints
the residual table of the projective transform (seed 1262-1280).

Argparse and printing only: the work is :mod:`engine.workflows.ortho` (``load_surface``,
``ortho_gsd``, ``orthophotos``, ``photoplan``); an option error of the workflow is reported
as the error of its flag.
"""
from __future__ import annotations

import os

from ..errors import InputError
from ._common import (POSITIVE, POSITIVE_INT, add_in_place_argument, guard_outputs, guard_photo_folders, id_list,
                      integer, stage_error, text)

__all__ = ["add_commands", "cmd_ortho", "cmd_rectify", "ortho_options"]

#: field of a workflow option error → its command-line flag (default ``--<field>``)
_FLAGS = {"feather_px": "--feather", "tile_px": "--tile", "gsd": "--gsd", "scale": "--scale", "dpi": "--dpi",
          "dem/plane": "--dem/--plane", "relief": "--relief", "plane": "--plane", "resampling": "--resampling",
          "max_pixels": "--max-pixels", "id": "--images", "image": "--images", "name": "--images"}
#: the owners of the workflow's option errors (other errors name a file and stay as they are)
_OWNERS = ("<ortho options>", "<ortho resolution>", "<ortho surface>", "<ortho grid>", "<rectify options>",
           "<names>")


def _args_call(fn, *args, **kw):
    try:
        return fn(*args, **kw)
    except InputError as e:
        err = stage_error(e, _FLAGS, _OWNERS)
        if err is e:
            raise
        raise err from None


def ortho_options(a):
    """The :class:`~engine.ortho.orthophoto.OrthoOptions` of ``pglab ortho``'s arguments; a bad
    value names the command-line option."""
    from ..ortho.orthophoto import OrthoOptions
    opt = OrthoOptions(resampling=a.resampling, true_ortho=a.true_ortho, feather_px=a.feather, tile_px=a.tile,
                       max_pixels=a.max_pixels)
    _args_call(opt.validate)
    return opt


def _plane_arg(text):
    """``--plane``: a JSON plane file when it exists, else comma-separated point ids."""
    if text is None or os.path.exists(text):
        return text
    return [s.strip() for s in text.split(",") if s.strip()]


def cmd_ortho(a):
    from ..io.project_csv import read_project
    from ..workflows import ortho as wf
    from ..workflows.photos import Photos

    opt = ortho_options(a)
    gsd = _args_call(wf.ortho_gsd, a.gsd, a.scale, a.dpi)
    guard_outputs(a, folders=[(a.out, "--out")], inputs=[a.project, a.dem, a.relief, a.dsm, a.image_dir])
    project = read_project(a.project)
    guard_photo_folders(a, project, a.out)
    ids = list(a.images) if a.images else None
    surface = _args_call(wf.load_surface, project, dem=a.dem, plane=_plane_arg(a.plane), relief=a.relief,
                         dsm=a.dsm, image_ids=ids)
    res = _args_call(wf.orthophotos, project, Photos(project, a.image_dir), surface, gsd, a.out, opt,
                     mosaic=a.mosaic, image_ids=ids)
    for o in res.outputs:
        r, g = o.result, o.result.grid
        if o.image_id is None:
            print(f"mosaic of {len(r.views)} images: {g.width} x {g.height} cells, coverage {r.coverage:.1%} "
                  f"-> {o.files[0]}")
        else:
            print(f"{o.image_id}: {g.width} x {g.height} cells, coverage {r.coverage:.1%}"
                  f"{f', occluded {r.n_occluded}' if opt.true_ortho else ''} -> {o.files[0]}")
    return res.to_dict()


def cmd_rectify(a):
    from ..workflows.ortho import photoplan

    stem = os.path.splitext(a.out)[0]
    guard_outputs(a, files=[(f, "--out") for f in (a.out, stem + ".tfw", stem + ".png")],
                  inputs=[a.image, a.control])
    res = _args_call(photoplan, a.image, a.control, a.gsd, a.out, resampling=a.resampling, epsg=a.epsg,
                     max_pixels=a.max_pixels)
    r, g = res.result, res.result.grid
    print(f"photoplan {g.width} x {g.height} cells at {g.gsd} m; projective fit of {len(r.residual_table)} points, "
          f"RMS {r.rms:.4f}")
    print(f"{'id':>10} {'vx':>10} {'vy':>10} {'v':>10}")
    for row in r.residual_table:
        print(f"{str(row['id']):>10} {row['vx']:10.4f} {row['vy']:10.4f} {row['v']:10.4f}")
    return res.to_dict()


def add_commands(add):
    from ..options import param_default
    from ..ortho.orthophoto import RESAMPLING, OrthoOptions
    from ..ortho.rectify import rectify
    o = OrthoOptions()
    p = add("ortho", cmd_ortho, "orthophoto(s) of oriented images on a DEM/DSM or a plane; mosaic, true ortho")
    p.add_argument("project")
    p.add_argument("--dem", help="DEM/DSM GeoTIFF (heights over world XY)")
    p.add_argument("--plane", help="P1,P2,P3 point ids (or ≥ 4 ids: best-fit plane) or a JSON plane file")
    p.add_argument("--relief", help="relief GeoTIFF in the plane frame (heights along the plane normal)")
    p.add_argument("--dsm", help="DSM for the visibility test (default: --dem / --relief)")
    p.add_argument("--gsd", type=POSITIVE, help="cell size [m]")
    p.add_argument("--scale", type=POSITIVE, help="drawing scale denominator (with --dpi instead of --gsd)")
    p.add_argument("--dpi", type=POSITIVE)
    p.add_argument("--resampling", default=str(o.resampling), choices=RESAMPLING)
    p.add_argument("--images", type=id_list, help="comma-separated image ids (default: all oriented)")
    p.add_argument("--mosaic", action="store_true", help="one mosaic.tif of all images")
    p.add_argument("--true-ortho", action="store_true", help="occlusion test against the DSM")
    p.add_argument("--feather", type=integer(0, 4096), default=o.feather_px,
                   help="seam feathering radius [cells] (mosaic)")
    p.add_argument("--tile", type=integer(16, 16384), default=o.tile_px,
                   help="processing tile size [cells], multiple of 16, 16 to 16384")
    p.add_argument("--max-pixels", type=POSITIVE_INT, default=o.max_pixels,
                   help=f"largest raster [cells]; every orthophoto's size is estimated first and a larger one "
                        f"refused (default {o.max_pixels})")
    p.add_argument("--image-dir", help="photo folder tried first (default: where images.csv says)")
    p.add_argument("--out", required=True, help="output folder (a non-empty one needs --overwrite)")
    add_in_place_argument(p)
    p = add("rectify", cmd_rectify, "single-image photoplan by the 2D projective transform (>= 4 points)")
    p.add_argument("image")
    p.add_argument("control", help="CSV id,u,v,X,Y")
    p.add_argument("--gsd", type=POSITIVE, required=True)
    p.add_argument("--out", required=True, type=text, help="output GeoTIFF")
    p.add_argument("--resampling", default=str(param_default(rectify, "resampling")), choices=RESAMPLING)
    p.add_argument("--epsg", type=integer(1, 999_999), help="CRS of X, Y (optional)")
    p.add_argument("--max-pixels", type=POSITIVE_INT, default=o.max_pixels,
                   help=f"largest raster [cells], estimated first (default {o.max_pixels})")
