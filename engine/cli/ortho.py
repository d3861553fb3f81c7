"""``pglab ortho`` and ``pglab rectify``: orthophotos, mosaics, plane orthos and photoplans.

::

    pglab ortho PROJECT --dem DEM.tif --gsd R [--resampling nearest|bilinear|bicubic|keys]
                [--images ID,...] [--mosaic] [--true-ortho] [--dsm DSM.tif] [--feather PX]
                [--image-dir PHOTOS] --out DIR      (photos: where images.csv says; --image-dir overrides)
    pglab ortho PROJECT --plane P1,P2,P3 | --plane PLANE.json [--relief RELIEF.tif] --gsd R
                [--scale 50 --dpi 300] --out DIR
    pglab rectify IMAGE CONTROL.csv --gsd R --out OUT.tif [--resampling ...]

``ortho`` writes ``DIR/<image id>_ortho.tif`` per image (or ``DIR/mosaic.tif`` with a PNG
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

__all__ = ["add_commands", "cmd_ortho", "cmd_rectify", "ortho_options"]

#: field of a workflow option error → its command-line flag (default ``--<field>``)
_FLAGS = {"feather_px": "--feather", "tile_px": "--tile", "gsd": "--gsd", "scale": "--scale", "dpi": "--dpi",
          "dem/plane": "--dem/--plane", "relief": "--relief", "plane": "--plane", "resampling": "--resampling"}
#: the owners of the workflow's option errors (other errors name a file and stay as they are)
_OWNERS = ("<ortho options>", "<ortho resolution>", "<ortho surface>")


def _flag_error(e: InputError) -> InputError:
    """An option error of the workflow as the error of the command-line flag."""
    if e.file not in _OWNERS:
        return e
    return InputError("<command line>", None, _FLAGS.get(e.field, f"--{e.field}"), e.problem)


def _args_call(fn, *args, **kw):
    try:
        return fn(*args, **kw)
    except InputError as e:
        err = _flag_error(e)
        if err is e:
            raise
        raise err from None


def ortho_options(a):
    """The :class:`~engine.ortho.orthophoto.OrthoOptions` of ``pglab ortho``'s arguments; a bad
    value names the command-line option."""
    from ..ortho.orthophoto import OrthoOptions
    opt = OrthoOptions(resampling=a.resampling, true_ortho=a.true_ortho, feather_px=a.feather, tile_px=a.tile)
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

    project = read_project(a.project)
    opt = ortho_options(a)
    gsd = _args_call(wf.ortho_gsd, a.gsd, a.scale, a.dpi)
    ids = [s.strip() for s in a.images.split(",")] if a.images else None
    surface = _args_call(wf.load_surface, project, dem=a.dem, plane=_plane_arg(a.plane), relief=a.relief,
                         dsm=a.dsm, image_ids=ids)
    res = wf.orthophotos(project, Photos(project, a.image_dir), surface, gsd, a.out, opt, mosaic=a.mosaic,
                         image_ids=ids)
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

    res = _args_call(photoplan, a.image, a.control, a.gsd, a.out, resampling=a.resampling, epsg=a.epsg)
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
    p.add_argument("--gsd", type=float, help="cell size [m]")
    p.add_argument("--scale", type=float, help="drawing scale denominator (with --dpi instead of --gsd)")
    p.add_argument("--dpi", type=float)
    p.add_argument("--resampling", default=str(o.resampling), choices=RESAMPLING)
    p.add_argument("--images", help="comma-separated image ids (default: all oriented)")
    p.add_argument("--mosaic", action="store_true", help="one mosaic.tif of all images")
    p.add_argument("--true-ortho", action="store_true", help="occlusion test against the DSM")
    p.add_argument("--feather", type=int, default=o.feather_px, help="seam feathering radius [cells] (mosaic)")
    p.add_argument("--tile", type=int, default=o.tile_px, help="processing tile size [cells], multiple of 16")
    p.add_argument("--image-dir", help="photo folder tried first (default: where images.csv says)")
    p.add_argument("--out", required=True, help="output folder")
    p = add("rectify", cmd_rectify, "single-image photoplan by the 2D projective transform (>= 4 points)")
    p.add_argument("image")
    p.add_argument("control", help="CSV id,u,v,X,Y")
    p.add_argument("--gsd", type=float, required=True)
    p.add_argument("--out", required=True, help="output GeoTIFF")
    p.add_argument("--resampling", default=str(param_default(rectify, "resampling")), choices=RESAMPLING)
    p.add_argument("--epsg", type=int, help="CRS of X, Y (optional)")
