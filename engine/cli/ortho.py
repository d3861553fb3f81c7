"""``pglab ortho`` and ``pglab rectify``: orthophotos, mosaics, plane orthos and photoplans.

::

    pglab ortho PROJECT --dem DEM.tif --gsd R [--resampling nearest|bilinear|bicubic|keys]
                [--images ID,...] [--mosaic] [--true-ortho] [--dsm DSM.tif] [--feather PX]
                [--image-dir PHOTOS] --out DIR      (photos: where images.csv says; --image-dir overrides)
    pglab ortho PROJECT --plane P1,P2,P3 | --plane PLANE.json [--relief RELIEF.tif] --gsd R
                [--scale 50 --dpi 300] --out DIR
    pglab rectify IMAGE CONTROL.csv --gsd R --out OUT.tif [--resampling ...]

``ortho`` writes ``DIR/<image id>_ortho.tif`` per image (or ``DIR/mosaic.tif``) in the DEM's CRS
(GeoKeys copied) with a world file and ``.prj``, no-data outside the photo, plus a PNG preview.
With ``--plane`` the raster is in the plane frame (``a`` right, ``b`` up, metres; no CRS). A
plane file is JSON ``{"origin": [..], "e1": [..], "e2": [..]}`` or ``{"points": [[..], ..]}``
(best-fit plane, up = +Z).  ``rectify`` reads control points ``id,u,v,X,Y`` and prints the
residual table of the projective transform (seed 1262-1280).
"""
from __future__ import annotations

import json
import os

import numpy as np

from ..errors import DegenerateGeometryError, InputError

__all__ = ["add_commands", "cmd_ortho", "cmd_rectify", "ortho_options"]


def _plane_from_arg(arg, project, views):
    from ..ortho.orthophoto import OrthoPlane

    toward = np.mean([v.X0 for v in views], axis=0) if views else None
    if os.path.exists(arg):
        try:
            with open(arg, encoding="utf-8") as fh:
                d = json.load(fh)
        except (OSError, ValueError) as e:
            raise InputError(arg, None, "plane", f"not a JSON plane file ({e})") from None
        if "points" in d:
            return OrthoPlane.fit(np.asarray(d["points"], float), up=d.get("up", (0, 0, 1)), toward=toward)
        try:
            return OrthoPlane(origin=d["origin"], e1=d["e1"], e2=d["e2"])
        except KeyError as e:
            raise InputError(arg, None, str(e.args[0]), "missing key (origin, e1, e2 or points)") from None
    ids = [s.strip() for s in arg.split(",") if s.strip()]
    pts = []
    for pid in ids:
        pt = project.points.get(pid)
        if pt is None or pt.XYZ is None or not np.all(np.isfinite(pt.XYZ)):
            raise InputError(os.path.join(project.path or ".", "points.csv"), None, "id",
                             f"plane point '{pid}' unknown or without XYZ")
        pts.append(np.asarray(pt.XYZ, float))
    if len(pts) == 3:
        return OrthoPlane.from_points(*pts, up=(0.0, 0.0, 1.0), toward=toward)
    return OrthoPlane.fit(np.array(pts), up=(0.0, 0.0, 1.0), toward=toward)


def ortho_options(a):
    """The :class:`~engine.ortho.orthophoto.OrthoOptions` of ``pglab ortho``'s arguments; a bad
    value names the command-line option."""
    from ..ortho.orthophoto import OrthoOptions
    opt = OrthoOptions(resampling=a.resampling, true_ortho=a.true_ortho, feather_px=a.feather, tile_px=a.tile)
    try:
        opt.validate()
    except InputError as e:
        raise InputError("<command line>", None, {"feather_px": "--feather", "tile_px": "--tile"}.get(
            e.field, f"--{e.field}"), e.problem) from None
    return opt


def cmd_ortho(a):
    from ..io.project_csv import read_project
    from ..io.raster import read_geotiff, write_geotiff, write_png_preview
    from ..ortho.orthophoto import OrthoView, gsd_from_scale, orthomosaic, write_orthophoto
    from ..workflows.photos import Photos

    project = read_project(a.project)
    opt = ortho_options(a)
    if (a.dem is None) == (a.plane is None):
        raise InputError("<command line>", None, "--dem/--plane", "give exactly one of --dem or --plane")
    gsd = a.gsd
    if gsd is None:
        if a.scale is None or a.dpi is None:
            raise InputError("<command line>", None, "--gsd", "give --gsd or --scale and --dpi")
        gsd = gsd_from_scale(a.scale, a.dpi)
    if not gsd > 0:
        raise InputError("<command line>", None, "--gsd", "must be positive")
    ids = [s.strip() for s in a.images.split(",")] if a.images else \
        [i for i, im in project.images.items() if im.oriented]
    views = []
    for iid in ids:
        im = project.images.get(iid)
        if im is None:
            raise InputError(os.path.join(a.project, "images.csv"), None, "id", f"unknown image '{iid}'")
        if not im.oriented:
            raise DegenerateGeometryError(f"image {iid} is not oriented (run pglab adjust first)")
        views.append(OrthoView(None, project.camera_of(iid), im.R(), np.asarray(im.X0, float), iid))
    if not views:
        raise DegenerateGeometryError("no oriented images to orthorectify")
    georef = None
    relief = None
    dsm = None
    if a.dem is not None:
        surface, georef = read_geotiff(a.dem, as_dem=True)
    else:
        surface = _plane_from_arg(a.plane, project, views)
        if a.relief:
            relief, _ = read_geotiff(a.relief, as_dem=True)
    if a.dsm:
        dsm, _ = read_geotiff(a.dsm, as_dem=True)
    os.makedirs(a.out, exist_ok=True)
    out = {"gsd_m": gsd, "resampling": a.resampling, "outputs": []}
    epsg = georef.epsg if georef is not None else None
    photos = Photos(project, a.image_dir)
    photos.paths([v.id for v in views])  # every photo found before the long work starts
    for v in views:
        v.image = photos.pixels(v.id)
    if a.mosaic:
        res = orthomosaic(views, surface, gsd, relief=relief, dsm=dsm, **opt.kwargs(mosaic=True))
        path = os.path.join(a.out, "mosaic.tif")
        g = res.grid
        files = write_geotiff(path, res.image, g.x_min, g.y_max, g.gsd, g.gsd, epsg=epsg, nodata=res.nodata,
                              geokeys=None if georef is None else georef.geokeys,
                              wkt=None if georef is None else georef.wkt, tile=256)
        files += write_png_preview(os.path.join(a.out, "mosaic.png"), res.image, res.valid)
        d = res.to_dict()
        d["files"] = files
        out["outputs"].append(d)
        print(f"mosaic of {len(views)} images: {g.width} x {g.height} cells, coverage {res.coverage:.1%} -> {path}")
    else:
        for v in views:
            path = os.path.join(a.out, f"{v.id}_ortho.tif")
            res = write_orthophoto(path, v.image, v.camera, v.R, v.X0, surface, gsd, relief=relief, dsm=dsm,
                                   georef=georef, **opt.kwargs())
            d = res.to_dict()
            d["image"] = v.id
            out["outputs"].append(d)
            print(f"{v.id}: {res.grid.width} x {res.grid.height} cells, coverage {res.coverage:.1%}"
                  f"{f', occluded {res.n_occluded}' if a.true_ortho else ''} -> {path}")
    return out


def cmd_rectify(a):
    from ..io.raster import read_image, write_geotiff, write_png_preview
    from ..ortho.rectify import read_control_csv, rectify

    img = read_image(a.image)
    ids, uv, XY = read_control_csv(a.control)
    res = rectify(img, uv, XY, a.gsd, ids=ids, resampling=a.resampling)
    g = res.grid
    files = write_geotiff(a.out, res.image, g.x_min, g.y_max, g.gsd, g.gsd, epsg=a.epsg, nodata=res.nodata)
    if a.out.lower().endswith((".tif", ".tiff")):
        files += write_png_preview(os.path.splitext(a.out)[0] + ".png", res.image, res.valid)
    print(f"photoplan {g.width} x {g.height} cells at {g.gsd} m; projective fit of {len(ids)} points, "
          f"RMS {res.transform.rms if res.transform.rms is not None else float('nan'):.4f}")
    print(f"{'id':>10} {'vx':>10} {'vy':>10} {'v':>10}")
    for r in res.residual_table:
        print(f"{str(r['id']):>10} {r['vx']:10.4f} {r['vy']:10.4f} {r['v']:10.4f}")
    d = res.to_dict()
    d["files"] = files
    return d


def add_commands(add):
    from ..ortho.orthophoto import RESAMPLING, OrthoOptions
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
    p.add_argument("--resampling", default=str(o.resampling), choices=RESAMPLING)
    p.add_argument("--epsg", type=int, help="CRS of X, Y (optional)")
