"""The orthophoto workflow: views, surface, orthophotos or mosaic, files — written once.

``pglab ortho``, ``pglab rectify`` and the sample's relief-plane ortho
(blend_samples/pipeline.py, ``stage_ortho``) call these functions and only print or store what
comes back; the engine stages are :mod:`engine.ortho.orthophoto` and :mod:`engine.ortho.rectify`
(docs/ortho.md).

Chain
-----
1. The views: :func:`oriented_image_ids` checks the image ids (default every oriented image)
   and :func:`ortho_views` builds one :class:`~engine.ortho.orthophoto.OrthoView` per image
   (camera, ``R`` = world_from_photo, ``X0``) with the photo's stored raster from
   :class:`engine.workflows.photos.Photos` (the one photo rule; any bit depth).  Every photo
   is found before the long work starts.
2. The surface (:class:`OrthoSurface`, :func:`load_surface`): a DEM/DSM GeoTIFF (heights over
   world X, Y; its CRS is copied to the outputs), or a plane — :func:`plane_from_points`
   (3 point ids: the plane through them; ≥ 4: the least-squares plane), :func:`read_plane_file`
   (JSON ``{"origin", "e1", "e2"}`` or ``{"points": [[X, Y, Z], …], "up": …}``) — with an
   optional relief DEM in the plane frame (heights along the normal); the plane's normal is
   turned towards the mean projection centre of the views.  An optional DSM is the surface of
   the visibility test of a true ortho (default the DEM or the relief).
3. The cell size: :func:`ortho_gsd` (a GSD, or a drawing scale and print resolution:
   :func:`~engine.ortho.orthophoto.gsd_from_scale`).
4. :func:`orthophotos`: one orthophoto per image, streamed into ``OUT/<image id>_ortho.tif`` (the id
   made a safe file name, :mod:`engine.io.names`)
   (:func:`~engine.ortho.orthophoto.write_orthophoto`, bounded memory), or the mosaic of all
   views (:func:`~engine.ortho.orthophoto.orthomosaic`, best view per cell, feathered seams)
   written by :func:`write_ortho_raster` to ``OUT/<name>.tif`` + world file + ``.prj`` (when
   the CRS is known) + ``OUT/<name>.png`` preview (with its ``.pgw``).
5. :func:`photoplan`: the single-image photoplan of ``pglab rectify`` (projective transform
   from ≥ 4 control points ``id,u,v,X,Y``), written by :func:`write_ortho_raster` as well.

Errors: bad input raises :class:`~engine.errors.InputError` naming the file (``images.csv``,
``points.csv``, the plane file) or the option (``<ortho surface>``, ``<ortho resolution>``,
``<ortho options>``) and the field; images that are not oriented, collinear plane points or an
empty ortho area raise a :class:`~engine.errors.DegenerateGeometryError`.  Progress goes
through :mod:`engine.progress` (one :func:`~engine.progress.scaled` part per image).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import DegenerateGeometryError, InputError
from ..options import is_real, options_error
from ..geometry.collinearity import DEM
from ..io.jsonio import read_json
from ..ortho.orthophoto import OrthoOptions, OrthoPlane, OrthoResult, OrthoView
from ..progress import StageMeter, report, scaled

__all__ = ["OrthoSurface", "OrthoOutput", "OrthophotoResult", "PhotoplanResult", "oriented_image_ids",
           "ortho_views", "plane_from_points", "read_plane_file", "load_surface", "ortho_gsd",
           "write_ortho_raster", "orthophotos", "photoplan", "MOSAIC_NAME", "PREVIEW_MAX_SIZE"]

#: file name stem of the mosaic (``OUT/mosaic.tif``, ``OUT/mosaic.png``)
MOSAIC_NAME = "mosaic"
#: longest side of the PNG preview [px] (None = full size)
PREVIEW_MAX_SIZE = 2048
#: tile size of the GeoTIFF of an in-memory raster (mosaic, photoplan) [px]
_GEOTIFF_TILE = 256


def _images_csv(project) -> str:
    return os.path.join(project.path or ".", "images.csv")


# =============================================================================== views
def oriented_image_ids(project, image_ids=None) -> list[str]:
    """The image ids of an ortho run: ``image_ids`` checked, default every oriented image.

    Raises
    ------
    InputError
        ``<project>/images.csv: id: unknown image '…'``.
    DegenerateGeometryError
        An image is not oriented, or there is no oriented image.
    """
    if image_ids is None:
        ids = [i for i, im in project.images.items() if im.oriented]
    else:
        ids = [str(i).strip() for i in image_ids]
    for iid in ids:
        im = project.images.get(iid)
        if im is None:
            raise InputError(_images_csv(project), None, "id", f"unknown image '{iid}'")
        if not im.oriented:
            raise DegenerateGeometryError(f"image {iid} is not oriented (run pglab adjust first)")
    if not ids:
        raise DegenerateGeometryError("no oriented images to orthorectify")
    return ids


def _view(project, iid: str, image=None) -> OrthoView:
    im = project.images[iid]
    return OrthoView(image, project.camera_of(iid), im.R(), np.asarray(im.X0, float), iid)


def ortho_views(project, photos, image_ids=None) -> list[OrthoView]:
    """One :class:`~engine.ortho.orthophoto.OrthoView` per oriented image, with its photo.

    Parameters
    ----------
    project : engine.project.Project
    photos : engine.workflows.photos.Photos
        The photo loader (the views get :meth:`~engine.workflows.photos.Photos.pixels`: the
        stored raster, ``(H, W)`` or ``(H, W, C)``, its dtype).
    image_ids : sequence of str, optional
        Default every oriented image (:func:`oriented_image_ids`).

    Every photo is looked up before any is read (a missing one raises ``InputError`` first).
    """
    ids = oriented_image_ids(project, image_ids)
    photos.paths(ids)
    return [_view(project, iid, photos.pixels(iid)) for iid in ids]


def _toward(project, image_ids) -> np.ndarray:
    """Mean projection centre of the views: the side a plane's normal points to."""
    return np.mean([np.asarray(project.images[i].X0, float) for i in image_ids], axis=0)


# =============================================================================== planes
def plane_from_points(project, point_ids, toward=None, up=(0.0, 0.0, 1.0)) -> OrthoPlane:
    """The plane of object points of the project: through 3 of them, or their least-squares
    plane (≥ 4); the normal towards ``toward`` (e.g. the mean projection centre), ``e2`` = ``up``
    projected into the plane.

    Raises
    ------
    InputError
        ``<ortho surface>: plane:`` fewer than 3 ids; ``<project>/points.csv: id:`` an id that
        is unknown or has no finite XYZ.
    CollinearPointsError
        The points are collinear.
    """
    ids = [str(p).strip() for p in point_ids if str(p).strip()]
    if len(ids) < 3:
        raise options_error("ortho surface", "plane", f"a plane needs at least 3 point ids, got {len(ids)} ({ids})")
    pts = []
    for pid in ids:
        pt = project.points.get(pid)
        if pt is None or pt.XYZ is None or not np.all(np.isfinite(pt.XYZ)):
            raise InputError(os.path.join(project.path or ".", "points.csv"), None, "id",
                             f"plane point '{pid}' unknown or without XYZ")
        pts.append(np.asarray(pt.XYZ, float))
    if len(pts) == 3:
        return OrthoPlane.from_points(*pts, up=up, toward=toward)
    return OrthoPlane.fit(np.array(pts), up=up, toward=toward)


def _vector3(value, path: str, name: str) -> np.ndarray:
    """Three finite numbers of a plane file's field ``name``, else InputError naming it."""
    try:
        v = np.asarray(value, float)
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InputError(path, None, name, f"expected three finite numbers [X, Y, Z], got {value!r}")
    return v


def read_plane_file(path, toward=None) -> OrthoPlane:
    """The plane of a JSON plane file (docs/ortho.md, "Orthophotos on any plane").

    ``{"origin": [X, Y, Z], "e1": [..], "e2": [..]}``: ``e1`` drawing right, ``e2`` drawing up
    (made orthogonal to ``e1``), normal ``e1 × e2`` as given.  ``{"points": [[X, Y, Z], …],
    "up": [..]}``: the least-squares plane of ≥ 3 points (``up`` default +Z), normal towards
    ``toward``.

    Raises
    ------
    InputError
        ``<file>: <field>: <problem>`` naming ``json`` (not JSON text), ``plane`` (not a JSON object), ``points``, ``up``,
        ``origin``, ``e1`` or ``e2`` (missing, not three finite numbers, zero, ``e2`` ∥ ``e1``).
    CollinearPointsError
        The points of a ``points`` file are collinear.
    """
    path = os.fspath(path)
    d = read_json(path, "plane file not found", allow_nan=True)  # _vector3 names a non-finite field
    if not isinstance(d, dict):
        raise InputError(path, None, "plane", "expected a JSON object with origin, e1, e2 or with points")
    if "points" in d:
        pts = d["points"]
        if not isinstance(pts, list) or len(pts) < 3:
            raise InputError(path, None, "points", "expected a list of at least 3 points [X, Y, Z]")
        P = np.array([_vector3(p, path, "points") for p in pts])
        up = _vector3(d.get("up", (0.0, 0.0, 1.0)), path, "up")
        if not np.linalg.norm(up) > 0:
            raise InputError(path, None, "up", "the up direction is the zero vector")
        return OrthoPlane.fit(P, up=up, toward=toward)
    for key in ("origin", "e1", "e2"):
        if key not in d:
            raise InputError(path, None, key, "missing key (origin, e1, e2 or points)")
    origin, e1, e2 = (_vector3(d[k], path, k) for k in ("origin", "e1", "e2"))
    scale = max(np.linalg.norm(e1), np.linalg.norm(e2))
    if not np.linalg.norm(e1) > 0:
        raise InputError(path, None, "e1", "the zero vector")
    if not np.linalg.norm(np.cross(e1, e2)) > 1e-9 * scale ** 2:
        raise InputError(path, None, "e2", "zero or parallel to e1: the plane is undetermined")
    return OrthoPlane(origin=origin, e1=e1, e2=e2)


# ============================================================================= surface
@dataclass
class OrthoSurface:
    """The surface of an ortho run (module docstring, "Chain", 2).

    Build it with :func:`load_surface` (files) or directly from engine objects.
    """

    surface: object                 #: DEM (heights over world X, Y) or OrthoPlane (map frame a, b, h)
    georef: object = None           #: engine.io.raster.GeoRef of the DEM file (its CRS), None for a plane
    relief: DEM | None = None       #: heights along the plane normal, in the plane frame (plane only)
    dsm: DEM | None = None          #: surface of the visibility test (true ortho); None = the DEM / relief
    sources: dict = field(default_factory=dict)  #: where each part came from: {"dem"|"plane"|"relief"|"dsm": str}

    def __post_init__(self):
        if not isinstance(self.surface, (DEM, OrthoPlane)):
            raise TypeError("OrthoSurface.surface must be a DEM or an OrthoPlane")
        if self.relief is not None and not isinstance(self.surface, OrthoPlane):
            raise _relief_with_dem()

    @property
    def plane(self) -> OrthoPlane | None:
        """The plane frame (None: terrain in world X, Y)."""
        return self.surface if isinstance(self.surface, OrthoPlane) else None

    @property
    def epsg(self) -> int | None:
        return getattr(self.georef, "epsg", None)

    def to_dict(self) -> dict:
        return {"kind": "plane" if self.plane is not None else "dem",
                "plane": None if self.plane is None else self.plane.to_dict(), "epsg": self.epsg,
                "relief": self.relief is not None, "dsm": self.dsm is not None, "sources": dict(self.sources)}


def _relief_with_dem() -> InputError:
    return options_error("ortho surface", "relief", "a relief belongs to a plane; a DEM is its own relief")


def _read_dem(path):
    """``(DEM, GeoRef)`` of a GeoTIFF (errors name the file), or ``(dem, None)`` of a DEM."""
    from ..io.raster import read_geotiff
    if isinstance(path, DEM):
        return path, None
    return read_geotiff(os.fspath(path), as_dem=True)


def load_surface(project, *, dem=None, plane=None, relief=None, dsm=None, image_ids=None) -> OrthoSurface:
    """The :class:`OrthoSurface` of exactly one of ``dem`` or ``plane``.

    Parameters
    ----------
    project : engine.project.Project
        The points of a plane given by ids; the projection centres the plane normal faces.
    dem : str, os.PathLike or DEM, optional
        DEM/DSM GeoTIFF (heights over world X, Y); its CRS goes to the outputs.
    plane : OrthoPlane, str / os.PathLike (a JSON plane file) or sequence of point ids, optional
    relief : str, os.PathLike or DEM, optional
        Relief GeoTIFF in the plane frame (plane only).
    dsm : str, os.PathLike or DEM, optional
        Surface of the visibility test of a true ortho (default the DEM / relief).
    image_ids : sequence of str, optional
        The views (default every oriented image): their mean projection centre is the side the
        plane's normal points to.

    Raises
    ------
    InputError
        ``<ortho surface>: dem/plane:`` none or both given; ``relief:`` with a DEM; the errors
        of :func:`read_plane_file`, :func:`plane_from_points`, :func:`oriented_image_ids` and of
        the GeoTIFF reader (naming the file).
    """
    if (dem is None) == (plane is None):
        raise options_error("ortho surface", "dem/plane", "give exactly one of a DEM or a plane")
    if relief is not None and dem is not None:
        raise _relief_with_dem()
    ids = oriented_image_ids(project, image_ids)
    sources = {}
    georef = rel = None
    if dem is not None:
        surface, georef = _read_dem(dem)
        sources["dem"] = "DEM" if isinstance(dem, DEM) else os.fspath(dem)
    elif isinstance(plane, OrthoPlane):
        surface = plane
        sources["plane"] = "plane"
    elif isinstance(plane, (str, os.PathLike)):
        surface = read_plane_file(plane, toward=_toward(project, ids))
        sources["plane"] = os.fspath(plane)
    else:
        surface = plane_from_points(project, plane, toward=_toward(project, ids))
        sources["plane"] = ",".join(str(p) for p in plane)
    if relief is not None:
        rel, _ = _read_dem(relief)
        sources["relief"] = "DEM" if isinstance(relief, DEM) else os.fspath(relief)
    dsm_dem = None
    if dsm is not None:
        dsm_dem, _ = _read_dem(dsm)
        sources["dsm"] = "DEM" if isinstance(dsm, DEM) else os.fspath(dsm)
    return OrthoSurface(surface, georef=georef, relief=rel, dsm=dsm_dem, sources=sources)


def ortho_gsd(gsd_m=None, scale=None, dpi=None) -> float:
    """The cell size [map units]: ``gsd_m``, else from a drawing scale 1:``scale`` at ``dpi``
    (:func:`~engine.ortho.orthophoto.gsd_from_scale`; ``gsd_m`` wins when both are given).

    Raises
    ------
    InputError
        ``<ortho resolution>: gsd:`` neither given, or not a positive finite number; ``scale`` /
        ``dpi``: not a positive number.
    """
    from ..ortho.orthophoto import gsd_from_scale
    if gsd_m is None:
        if scale is None or dpi is None:
            raise options_error("ortho resolution", "gsd", "give a cell size, or a drawing scale and dpi")
        return gsd_from_scale(scale, dpi)
    if not (is_real(gsd_m) and math.isfinite(gsd_m) and gsd_m > 0):
        raise options_error("ortho resolution", "gsd", f"{gsd_m!r}: must be positive")
    return float(gsd_m)


# =============================================================================== files
def write_ortho_raster(path, result, georef=None, *, epsg=None, preview: bool = True,
                       preview_max_size: int | None = PREVIEW_MAX_SIZE) -> list[str]:
    """Write an in-memory ortho raster (mosaic, photoplan): GeoTIFF + world file (+ ``.prj``)
    and a PNG preview.

    Parameters
    ----------
    path : str or os.PathLike
        The GeoTIFF; the preview is ``<path without extension>.png`` with its ``.pgw``.
    result : OrthoResult or RectifyResult
        ``image`` ``(H, W[, C])``, ``valid`` ``(H, W)``, ``grid``, ``nodata``.
    georef : engine.io.raster.GeoRef, optional
        CRS of the source DEM (GeoKeys copied, its WKT in the ``.prj``).
    epsg : int, optional
        CRS when ``georef`` has none.
    preview : bool
        Write the PNG preview.
    preview_max_size : int or None
        Longest side of the preview [px] (strided; None = full size).

    Returns
    -------
    list of str
        The files written (``.tif`` first).
    """
    from ..io.raster import write_geotiff, write_png_preview
    path = os.fspath(path)
    g = result.grid
    files = write_geotiff(path, result.image, g.x_min, g.y_max, g.gsd, g.gsd,
                          epsg=(georef.epsg if georef is not None and georef.epsg else epsg), nodata=result.nodata,
                          geokeys=None if georef is None else georef.geokeys,
                          wkt=None if georef is None else georef.wkt, tile=_GEOTIFF_TILE)
    if preview:
        files += write_png_preview(os.path.splitext(path)[0] + ".png", result.image, result.valid,
                                   max_size=preview_max_size, x_min=g.x_min, y_max=g.y_max, dx=g.gsd, dy=g.gsd)
    return files


# ================================================================================= run
@dataclass
class OrthoOutput:
    """One raster of :func:`orthophotos`: an image's orthophoto or the mosaic."""

    image_id: str | None          #: the image (None: the mosaic)
    result: OrthoResult           #: grid, counts; ``image``/``valid`` are None for a streamed orthophoto
    files: list = field(default_factory=list)  #: paths written (``.tif`` first)

    def to_dict(self) -> dict:
        d = self.result.to_dict()
        d["files"] = list(self.files)
        if self.image_id is not None:
            d["image"] = self.image_id
        return d


@dataclass
class OrthophotoResult:
    """What :func:`orthophotos` made."""

    gsd_m: float                  #: cell size [map units]
    options: OrthoOptions         #: the options used (validated)
    surface: OrthoSurface         #: the surface
    mosaic: bool                  #: one mosaic (True) or one orthophoto per image
    outputs: list = field(default_factory=list)  #: OrthoOutput per raster written
    seconds: float = 0.0          #: wall time [s]
    #: time and peak memory of :func:`orthophotos` (:meth:`engine.progress.StageMeter.to_dict`)
    usage: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"gsd_m": self.gsd_m, "resampling": str(self.options.resampling), "mosaic": self.mosaic,
                "options": self.options.to_dict(), "surface": self.surface.to_dict(),
                "outputs": [o.to_dict() for o in self.outputs], "seconds": self.seconds,
                "usage": {"ortho": dict(self.usage)}}


def orthophotos(project, photos, surface: OrthoSurface, gsd_m: float, out, options: OrthoOptions | None = None, *,
                mosaic: bool = False, image_ids=None, bounds=None, name: str = MOSAIC_NAME,
                preview_max_size: int | None = PREVIEW_MAX_SIZE, progress=None) -> OrthophotoResult:
    """Orthophotos of oriented images on a surface, written to the folder ``out``.

    Parameters
    ----------
    project : engine.project.Project
    photos : engine.workflows.photos.Photos
    surface : OrthoSurface
        DEM or plane (+ relief, DSM): :func:`load_surface`.
    gsd_m : float
        Cell size [map units] (:func:`ortho_gsd`).
    out : str or os.PathLike
        Output folder (created).
    options : OrthoOptions, optional
        Resampling, true ortho, feathering, tiles, nodata (default ``OrthoOptions()``).
    mosaic : bool
        One mosaic ``out/<name>.tif`` (+ ``.png`` preview) of all views instead of one
        ``out/<image id>_ortho.tif`` per image (streamed: no preview; the id made a safe file name by
        :func:`engine.io.names.safe_names`, two ids of one name are an InputError).
    image_ids : sequence of str, optional
        Default every oriented image.
    bounds : (a_min, b_min, a_max, b_max), optional
        Map-frame area (default the photos' footprints on the surface).
    name : str
        File name stem of the mosaic.
    preview_max_size : int or None
        Longest side of the mosaic's PNG preview (None = full size).
    progress : callable, optional
        ``progress(fraction, message)``; False raises :class:`~engine.errors.Cancelled`.

    Returns
    -------
    OrthophotoResult
    """
    from ..io.names import output_path, safe_name, safe_names
    from ..ortho.orthophoto import orthomosaic, planned_grid, write_orthophoto
    t0 = time.perf_counter()
    meter = StageMeter()
    with meter:
        opt = options if options is not None else OrthoOptions()
        opt.validate()
        gsd = ortho_gsd(gsd_m)
        ids = oriented_image_ids(project, image_ids)
        out = os.fspath(out)
        # before the long work: safe unique file names, every photo found, every raster's size
        names = {None: output_path(out, safe_name(name, "name") + ".tif")} if mosaic else \
            {iid: output_path(out, f"{n}_ortho.tif") for iid, n in safe_names(ids, "image").items()}
        photos.paths(ids)
        cams = [_view(project, iid) for iid in ids]
        for group in ([cams] if mosaic else [[v] for v in cams]):
            planned_grid(group, surface.surface, gsd, bounds, relief=surface.relief, max_pixels=opt.max_pixels)
        os.makedirs(out, exist_ok=True)
        res = OrthophotoResult(gsd_m=gsd, options=opt, surface=surface, mosaic=bool(mosaic))
        kw = {"relief": surface.relief, "dsm": surface.dsm, "bounds": bounds}
        if mosaic:
            views = ortho_views(project, photos, ids)
            m = orthomosaic(views, surface.surface, gsd, progress=scaled(progress, 0.0, 0.95), **kw,
                            **opt.kwargs(mosaic=True))
            report(progress, 0.95, f"writing {name}.tif")
            files = write_ortho_raster(names[None], m, surface.georef,
                                       preview_max_size=preview_max_size)
            res.outputs.append(OrthoOutput(None, m, files))
        else:
            for k, iid in enumerate(ids):
                p = scaled(progress, k / len(ids), (k + 1) / len(ids), f"{iid}: ")
                report(p, 0.0, "reading the photo")
                v = _view(project, iid, photos.pixels(iid))
                r = write_orthophoto(names[iid], v.image, v.camera, v.R, v.X0, surface.surface,
                                     gsd, georef=surface.georef, progress=p, **kw, **opt.kwargs())
                res.outputs.append(OrthoOutput(iid, r, list(r.files)))
        report(progress, 1.0, "orthophotos done")
    res.seconds = time.perf_counter() - t0
    res.usage = meter.to_dict()
    return res


# ============================================================================ photoplan
@dataclass
class PhotoplanResult:
    """What :func:`photoplan` made: the rectification and the files."""

    result: object                #: engine.ortho.rectify.RectifyResult (image, valid, grid, transform, residuals)
    files: list = field(default_factory=list)  #: paths written (``.tif`` first)

    def to_dict(self) -> dict:
        d = self.result.to_dict()
        d["files"] = list(self.files)
        return d


def photoplan(image, control, gsd_m: float, out, *, resampling=None, epsg: int | None = None,
              progress=None, max_pixels: int | None = None) -> PhotoplanResult:
    """Single-image photoplan (``pglab rectify``): projective transform from control points.

    Parameters
    ----------
    image : str, os.PathLike or ndarray
        The photo (undistorted: no lens model) or its file.
    control : str or os.PathLike
        CSV ``id,u,v,X,Y`` (:func:`engine.ortho.rectify.read_control_csv`).
    gsd_m : float
        Cell size [plane units].
    out : str or os.PathLike
        The GeoTIFF (+ world file); a ``.tif``/``.tiff`` gets a PNG preview beside it.
    resampling : str or Resampling, optional
        Default the one of :func:`engine.ortho.rectify.rectify`.
    epsg : int, optional
        CRS of X, Y.
    max_pixels : int, optional
        Largest raster [cells] (default :data:`engine.ortho.orthophoto.MAX_PIXELS`).

    Raises
    ------
    InputError
        Bad control file, photo or resampling; ``<ortho resolution>: gsd:`` a bad cell size.
    TooFewPointsError
        Fewer than 4 control points.
    """
    from ..io.raster import read_image
    from ..ortho.rectify import read_control_csv, rectify
    gsd = ortho_gsd(gsd_m)
    report(progress, 0.0, "reading the control points")
    ids, uv, XY = read_control_csv(control)
    if isinstance(image, (str, os.PathLike)) and not os.path.isfile(image):
        raise InputError(os.fspath(image), None, "image", "photo not found" if not os.path.exists(image)
                         else "is not a file")
    if isinstance(image, (str, os.PathLike)):
        try:
            img = np.asarray(read_image(os.fspath(image)))
        except InputError:
            raise
        except (OSError, ValueError) as e:  # e.g. PIL's UnidentifiedImageError: not an image
            raise InputError(os.fspath(image), None, "image", f"cannot be read as an image ({e})") from None
    else:
        img = np.asarray(image)
    report(progress, 0.2, "rectifying")
    kw = {} if resampling is None else {"resampling": str(resampling)}
    if max_pixels is not None:
        kw["max_pixels"] = max_pixels
    r = rectify(img, uv, XY, gsd, ids=ids, **kw)
    out = os.fspath(out)
    report(progress, 0.9, "writing")
    files = write_ortho_raster(out, r, epsg=epsg, preview=out.lower().endswith((".tif", ".tiff")))
    report(progress, 1.0, "photoplan done")
    return PhotoplanResult(r, files)
