"""GeoTIFF, world-file, ``.prj`` and PNG-preview input/output for DEMs and orthophotos.

Reading and writing go through ``tifffile`` (no hand-written TIFF, no GDAL, no pyproj).

Georeferencing tags understood
------------------------------
* ``ModelPixelScaleTag`` (33550) + ``ModelTiepointTag`` (33922): a north-up grid; the tie
  point maps raster ``(I, J)`` to model ``(X, Y)``.
* ``ModelTransformationTag`` (34264): a general affine 4×4 matrix (rotated rasters, e.g. the
  orthority NGI frames); kept in :attr:`GeoRef.transform` (GDAL geotransform order).
* ``GeoKeyDirectoryTag`` (34735) with ``GeoDoubleParamsTag`` (34736) and ``GeoAsciiParamsTag``
  (34737): the CRS.  The EPSG code of a projected (key 3072) or geographic (key 2048) CRS is
  reported when it is not "user defined" (32767).  ``GTRasterTypeGeoKey`` (1025) tells
  pixel-is-area (1, the tie point is the *corner* of the pixel) from pixel-is-point (2, the tie
  point is the pixel *centre*); on reading, pixel-is-point is converted to the corner convention
  of :class:`engine.geometry.collinearity.DEM` (``x_min = X_tie − dx/2``, ``y_max = Y_tie + dy/2``), the
  same rule GDAL applies.  Written files are always pixel-is-area.
* ``GDAL_NODATA`` (42113): ASCII no-data value; in a DEM no-data cells become NaN.

A :class:`GeoRef` carries the CRS beside the raster: :class:`engine.geometry.collinearity.DEM` remains the
one raster type of the engine (heights), images are plain arrays.  Writing with
``geokeys=src_georef.geokeys`` copies the source DEM's GeoKeys verbatim so that an orthophoto is
"in the DEM's CRS" even for user-defined projections (the NGI DEM is a user-defined transverse
Mercator "Lo25").

World file and ``.prj``
-----------------------
The world file (``.tfw`` beside a ``.tif``, ``.pgw`` beside a ``.png``) holds six lines
``dx, 0, 0, −dy, X of the centre of the upper-left pixel, Y of that centre`` (ESRI convention).
The ``.prj`` (ESRI WKT1) is copied from a ``.prj`` next to the source when one exists; else it
is generated from the EPSG code for WGS 84 geographic (4326) and WGS 84 / UTM zones
(326zz north, 327zz south), or from the GeoKeys of a user-defined transverse Mercator on WGS 84
(as in the NGI DEM).  Other CRSs get no ``.prj`` (documented gap: no CRS database, no pyproj).
"""
from __future__ import annotations

import os
import secrets
import warnings
from dataclasses import dataclass, field, asdict
from typing import Iterable

import numpy as np

from ..geometry.collinearity import DEM
from ..errors import InputError
from . import limits
from .atomic import write_files_atomically

__all__ = ["GeoRef", "read_geotiff", "write_geotiff", "write_world_file", "world_file_text", "world_file_numbers",
           "wkt_for", "write_png_preview", "read_image", "georef_of_dem"]

# TIFF tag codes
_T_PIXSCALE, _T_TIEPOINT, _T_TRANSFORM = 33550, 33922, 34264
_T_GEOKEYS, _T_GEODOUBLE, _T_GEOASCII, _T_NODATA = 34735, 34736, 34737, 42113
# GeoKey ids
_K_MODELTYPE, _K_RASTERTYPE, _K_CITATION = 1024, 1025, 1026
_K_GEOGRAPHIC, _K_PROJECTED, _K_PROJECTION, _K_COORDTRANS = 2048, 3072, 3074, 3075
_K_LINUNITS = 3076
_K_NATLONG, _K_NATLAT, _K_FE, _K_FN, _K_SCALE = 3080, 3081, 3082, 3083, 3092
_USER_DEFINED = 32767


@dataclass
class GeoRef:
    """Georeferencing of a raster: grid origin and spacing plus the CRS.

    Attributes
    ----------
    x_min, y_max : float
        World coordinates of the upper-left *corner* of the upper-left pixel.
    dx, dy : float
        Pixel size (both positive; rows go south).
    epsg : int or None
        EPSG code of the projected or geographic CRS (None if user-defined / unknown).
    pixel_is_area : bool
        Raster type of the *source* file (reading converts pixel-is-point to corners).
    geokeys : dict or None
        ``{"directory": [...], "double": [...] | None, "ascii": str | None}``: the raw GeoKey
        tags, for copying the CRS to derived rasters.
    nodata : float or None
    wkt : str or None
        ESRI WKT of the CRS (from a ``.prj`` beside the file, else generated, see module doc).
    transform : tuple of 6 floats or None
        GDAL geotransform ``(X0, a, b, Y0, d, e)`` with ``X = X0 + a·col + b·row`` (corner
        origin), set when the file uses ``ModelTransformationTag``.
    citation : str or None
    """

    x_min: float
    y_max: float
    dx: float
    dy: float
    epsg: int | None = None
    pixel_is_area: bool = True
    geokeys: dict | None = field(default=None, repr=False)
    nodata: float | None = None
    wkt: str | None = field(default=None, repr=False)
    transform: tuple | None = None
    citation: str | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["nodata"] is not None and not np.isfinite(d["nodata"]):
            d["nodata"] = str(d["nodata"])
        return d


def georef_of_dem(dem: DEM, like: GeoRef | None = None) -> GeoRef:
    """A :class:`GeoRef` for ``dem``'s grid, carrying the CRS of ``like`` (if given)."""
    g = GeoRef(float(dem.x_min), float(dem.y_max), float(dem.dx), float(dem.dy))
    if like is not None:
        g.epsg, g.geokeys, g.wkt, g.citation = like.epsg, like.geokeys, like.wkt, like.citation
    return g


# ------------------------------------------------------------------------------ GeoKeys
def _parse_geokeys(directory, doubles, ascii_) -> dict:
    """GeoKey id → value (int, float, tuple of floats or str)."""
    out = {}
    if directory is None:
        return out
    d = [int(v) for v in directory]
    n = d[3]
    for k in range(n):
        kid, loc, count, off = d[4 + 4 * k: 8 + 4 * k]
        if loc == 0:
            out[kid] = off
        elif loc == _T_GEODOUBLE and doubles is not None:
            vals = tuple(float(v) for v in doubles[off:off + count])
            out[kid] = vals[0] if count == 1 else vals
        elif loc == _T_GEOASCII and ascii_ is not None:
            out[kid] = ascii_[off:off + count].rstrip("|").rstrip("\x00")
    return out


def _minimal_geokeys(epsg: int) -> dict:
    """GeoKey directory for a bare EPSG code (4000–4999 geographic, anything else projected)."""
    geographic = 4000 <= int(epsg) < 5000
    keys = [(_K_MODELTYPE, 0, 1, 2 if geographic else 1), (_K_RASTERTYPE, 0, 1, 1),
            ((_K_GEOGRAPHIC if geographic else _K_PROJECTED), 0, 1, int(epsg))]
    d = [1, 1, 0, len(keys)]
    for k in keys:
        d.extend(k)
    return {"directory": d, "double": None, "ascii": None}


def _as_area_directory(directory) -> list[int]:
    """Copy of a GeoKey directory with ``GTRasterTypeGeoKey`` set to pixel-is-area."""
    d = [int(v) for v in directory]
    for k in range(d[3]):
        if d[4 + 4 * k] == _K_RASTERTYPE and d[5 + 4 * k] == 0:
            d[7 + 4 * k] = 1
    return d


# ---------------------------------------------------------------------------------- WKT
_WGS84_GEOGCS = ('GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,'
                 '298.257223563]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]]')


def _tm_wkt(name: str, lon0: float, lat0: float, k0: float, fe: float, fn: float) -> str:
    return (f'PROJCS["{name}",{_WGS84_GEOGCS},PROJECTION["Transverse_Mercator"],'
            f'PARAMETER["False_Easting",{fe!r}],PARAMETER["False_Northing",{fn!r}],'
            f'PARAMETER["Central_Meridian",{lon0!r}],PARAMETER["Scale_Factor",{k0!r}],'
            f'PARAMETER["Latitude_Of_Origin",{lat0!r}],UNIT["Meter",1.0]]')


def wkt_for(epsg: int | None = None, geokeys: dict | None = None) -> str | None:
    """Minimal ESRI WKT1 for the CRSs of the test data, or None when unknown.

    * EPSG 4326 — WGS 84 geographic;
    * EPSG 32601–32660 / 32701–32760 — WGS 84 / UTM zone N / S (k0 = 0.9996, FE 500 km,
      FN 0 / 10000 km);
    * a user-defined transverse Mercator on WGS 84 given by GeoKeys 3080–3092 (e.g. the NGI
      "Lo25" DEM: central meridian 25°, k0 = 1, no false origin).
    """
    if epsg is not None:
        e = int(epsg)
        if e == 4326:
            return _WGS84_GEOGCS
        if 32601 <= e <= 32660 or 32701 <= e <= 32760:
            zone = e % 100
            south = e >= 32701
            return _tm_wkt(f"WGS_1984_UTM_Zone_{zone}{'S' if south else 'N'}", -183.0 + 6.0 * zone, 0.0,
                           0.9996, 500000.0, 10000000.0 if south else 0.0)
    if geokeys:
        k = _parse_geokeys(geokeys.get("directory"), geokeys.get("double"), geokeys.get("ascii"))
        geog = k.get(_K_GEOGRAPHIC)
        if k.get(_K_COORDTRANS) == 1 and geog in (4326, None) and _K_NATLONG in k:
            name = str(k.get(_K_CITATION) or "Transverse_Mercator").split("+")[0].strip() or "Transverse_Mercator"
            return _tm_wkt(name.replace(" ", "_"), float(k.get(_K_NATLONG, 0.0)), float(k.get(_K_NATLAT, 0.0)),
                           float(k.get(_K_SCALE, 1.0)), float(k.get(_K_FE, 0.0)), float(k.get(_K_FN, 0.0)))
    return None


# ------------------------------------------------------------------------------ reading
def _tag(page, code):
    t = page.tags.get(code)
    return None if t is None else t.value


def _check_decoded_size(path, page, limit: int) -> None:
    """Refuse a page whose decoded raster would exceed ``limit`` bytes (before decoding it)."""
    try:
        shape = tuple(int(v) for v in page.shape)
        nbytes = int(np.prod(shape, dtype=object)) * np.dtype(page.dtype).itemsize
    except Exception as e:  # noqa: BLE001 - a corrupt header: tifffile raises many types
        raise InputError(path, None, "file", f"not a readable TIFF ({type(e).__name__}: {e})") from None
    if not shape or min(shape) < 1:
        raise InputError(path, None, "file", f"empty raster (shape {shape})")
    if nbytes > limit:
        raise InputError(path, None, "file", f"raster {shape} of {nbytes} bytes exceeds the limit of {limit} bytes")


def _read_pixels(path, tif, limit: int = limits.MAX_RASTER_BYTES):
    """Pixel array of page 0: tifffile, or OpenCV/Pillow when the codec needs imagecodecs (JPEG).

    Every decoding failure (truncated or corrupt tiles, a bad predictor, …) is an InputError
    ``(path, None, "file", …)``; a raster larger than ``limit`` bytes is refused before decoding.
    """
    try:
        page = tif.pages[0]
    except Exception as e:  # noqa: BLE001
        raise InputError(path, None, "file", f"not a readable TIFF ({type(e).__name__}: {e})") from None
    _check_decoded_size(path, page, limit)
    try:
        return page.asarray()
    except MemoryError:
        raise InputError(path, None, "file", "raster too large to decode in memory") from None
    except Exception as e:  # noqa: BLE001 - decoders raise zlib.error, ValueError, IndexError, …
        if not (isinstance(e, ValueError) and "imagecodecs" in str(e)):
            raise InputError(path, None, "file", f"pixel data cannot be decoded ({type(e).__name__}: {e})") from None
    import cv2
    arr = cv2.imread(os.fspath(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
        from PIL import Image as PILImage
        try:
            with PILImage.open(path) as im:
                return np.asarray(im)
        except Exception as e:  # noqa: BLE001
            raise InputError(path, None, "file", f"pixel data cannot be decoded ({type(e).__name__}: {e})") from None
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB if arr.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    return arr


def _finite_values(path, name, value, n_min: int) -> np.ndarray:
    """A numeric tag as a finite float array of at least ``n_min`` values."""
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, None, name, f"not numbers: {str(value)[:60]!r}") from None
    if a.size < n_min:
        raise InputError(path, None, name, f"{a.size} values, at least {n_min} expected")
    if not np.all(np.isfinite(a[:max(n_min, 1)])):
        raise InputError(path, None, name, "non-finite value")
    return a


def _geokey_tags(path, directory, doubles, ascii_):
    """The GeoKey tags checked: directory (ints, header + 4 per key), doubles finite, ASCII text."""
    if directory is not None:
        try:
            d = [int(v) for v in np.asarray(directory).reshape(-1)]
        except (TypeError, ValueError, OverflowError):
            raise InputError(path, None, "GeoKeyDirectoryTag", "not integers") from None
        if len(d) < 4 or len(d) < 4 + 4 * d[3] or d[3] < 0:
            raise InputError(path, None, "GeoKeyDirectoryTag",
                             f"{len(d)} values do not hold the {d[3] if len(d) >= 4 else '?'} keys it announces")
        directory = d
    if doubles is not None:
        doubles = _finite_values(path, "GeoDoubleParamsTag", doubles, 0)
        if not np.all(np.isfinite(doubles)):
            raise InputError(path, None, "GeoDoubleParamsTag", "non-finite value")
        doubles = doubles.tolist()
    if ascii_ is not None:
        if isinstance(ascii_, bytes):
            try:
                ascii_ = ascii_.decode("ascii")
            except UnicodeDecodeError:
                raise InputError(path, None, "GeoAsciiParamsTag", "non-ASCII text") from None
        ascii_ = str(ascii_)
        if not ascii_.isascii() or not all(ch.isprintable() or ch in "\x00\n" for ch in ascii_):
            raise InputError(path, None, "GeoAsciiParamsTag", "non-ASCII or control characters (not copied)")
    return directory, doubles, ascii_


def read_geotiff(path, as_dem: bool | None = None, band: int = 0):
    """Read a GeoTIFF.

    Parameters
    ----------
    path : str or os.PathLike
    as_dem : bool or None
        Return a :class:`DEM` (band ``band`` as float, no-data → NaN) or the raw array.  None:
        a DEM for single-band floating-point or 16/32-bit integer files without photometric RGB.
    band : int
        Band used for a DEM of a multi-band (not RGB) file.

    Returns
    -------
    (DEM or ndarray, GeoRef)
        Arrays are ``(H, W)`` or ``(H, W, C)`` in the file's dtype.

    Raises
    ------
    InputError
        Missing file or not a regular file (or larger than ``limits.MAX_BYTES["tiff"]``), not a
        TIFF, undecodable pixels (truncated or corrupt tiles, bad predictor), a decoded raster
        beyond ``limits.MAX_RASTER_BYTES``, no or malformed georeferencing (short tie point,
        non-finite values, pixel size not positive and finite, a GeoKey directory shorter than
        it announces, non-ASCII GeoASCII text), a bad ``GDAL_NODATA``, a DEM that is not one band
        of a real integer or float type (complex, bool, RGB) or a rotated grid requested as a
        DEM.
    """
    import tifffile

    path = os.fspath(path)
    limits.check_regular_file(path, limits.MAX_BYTES["tiff"], "GeoTIFF not found")
    try:
        tif = tifffile.TiffFile(path)
    except Exception as e:  # noqa: BLE001 - any parse failure is an input problem
        raise InputError(path, None, "file", f"not a readable TIFF ({e})") from None
    with tif:
        try:
            page = tif.pages[0]
            scale, tie, mtx = _tag(page, _T_PIXSCALE), _tag(page, _T_TIEPOINT), _tag(page, _T_TRANSFORM)
            directory, doubles, ascii_ = _tag(page, _T_GEOKEYS), _tag(page, _T_GEODOUBLE), _tag(page, _T_GEOASCII)
            nodata_s = _tag(page, _T_NODATA)
            photometric_rgb = int(page.photometric) == 2
        except Exception as e:  # noqa: BLE001
            raise InputError(path, None, "file", f"not a readable TIFF ({type(e).__name__}: {e})") from None
        arr = _read_pixels(path, tif)
    directory, doubles, ascii_ = _geokey_tags(path, directory, doubles, ascii_)
    try:
        keys = _parse_geokeys(directory, doubles, ascii_)
    except (IndexError, TypeError, ValueError):
        raise InputError(path, None, "GeoKeyDirectoryTag", "malformed key entries") from None
    is_area = keys.get(_K_RASTERTYPE, 1) != 2
    transform = None
    if scale is not None and tie is not None:
        sc = _finite_values(path, "ModelPixelScaleTag", scale, 2)
        tp = _finite_values(path, "ModelTiepointTag", tie, 6)
        dx, dy = float(sc[0]), float(sc[1])
        I, J, _, X, Y = (float(v) for v in tp[:5])
        x_min, y_max = X - I * dx, Y + J * dy
    elif mtx is not None:
        m = _finite_values(path, "ModelTransformationTag", mtx, 16)[:16].reshape(4, 4)
        transform = (float(m[0, 3]), float(m[0, 0]), float(m[0, 1]), float(m[1, 3]), float(m[1, 0]), float(m[1, 1]))
        x_min, y_max = transform[0], transform[3]
        dx, dy = float(np.hypot(m[0, 0], m[1, 0])), float(np.hypot(m[0, 1], m[1, 1]))
        if abs(m[0, 1]) < 1e-12 * dx and abs(m[1, 0]) < 1e-12 * dy and m[0, 0] > 0 and m[1, 1] < 0:
            transform = None  # north-up after all
    else:
        raise InputError(path, None, "ModelPixelScaleTag", "no georeferencing (ModelPixelScale/ModelTiepoint "
                         "or ModelTransformation tags missing)")
    field_ = "ModelPixelScaleTag" if mtx is None or scale is not None else "ModelTransformationTag"
    for v in (dx, dy):
        if not (np.isfinite(v) and 0 < v <= limits.MAX_COORDINATE):
            raise InputError(path, None, field_, f"pixel size {v!r} is not positive and finite (≤ {limits.MAX_COORDINATE:g})")
    if not is_area and transform is None:
        x_min, y_max = x_min - 0.5 * dx, y_max + 0.5 * dy
    for v in (x_min, y_max):
        if not (np.isfinite(v) and abs(v) <= limits.MAX_COORDINATE):
            raise InputError(path, None, field_, f"grid origin {v!r} beyond ±{limits.MAX_COORDINATE:g}")
    epsg = None
    for kid in (_K_PROJECTED, _K_GEOGRAPHIC):
        v = keys.get(kid)
        if isinstance(v, int) and v not in (0, _USER_DEFINED):
            if kid == _K_GEOGRAPHIC and keys.get(_K_MODELTYPE) == 1:
                continue  # geographic base of a (user-defined) projected CRS
            epsg = v
            break
    nodata = None
    if nodata_s is not None:
        text = str(nodata_s).strip().strip("\x00").strip()
        if not (limits.is_number_text(text) or limits.NONFINITE_TEXT.match(text)):
            raise InputError(path, None, "GDAL_NODATA", f"not a number: {str(nodata_s)[:40]!r}")
        nodata = float(text)
    geokeys = None
    if directory is not None:
        geokeys = {"directory": list(directory), "double": doubles, "ascii": ascii_}
    prj = os.path.splitext(path)[0] + ".prj"
    wkt = None
    if os.path.exists(prj):
        wkt = limits.read_bounded(prj, limits.MAX_BYTES["world"]).decode("utf-8", errors="replace").strip() or None
    if wkt is None:
        wkt = wkt_for(epsg, geokeys)
    g = GeoRef(x_min=float(x_min), y_max=float(y_max), dx=dx, dy=dy, epsg=epsg, pixel_is_area=is_area,
               geokeys=geokeys, nodata=nodata, wkt=wkt, transform=transform,
               citation=keys.get(_K_CITATION) if isinstance(keys.get(_K_CITATION), str) else None)
    real = arr.dtype.kind in "iuf"
    if as_dem is None:
        as_dem = real and (arr.ndim == 2 or (arr.ndim == 3 and not photometric_rgb and arr.shape[2] == 1)) and \
            (np.issubdtype(arr.dtype, np.floating) or arr.dtype.itemsize >= 2)
    if not as_dem:
        return arr, g
    if not real:
        raise InputError(path, None, "file", f"a DEM must hold real integer or float heights (dtype {arr.dtype})")
    if photometric_rgb or arr.ndim not in (2, 3):
        raise InputError(path, None, "file", f"a DEM must be one band of heights (got a raster of shape "
                                             f"{arr.shape}{', RGB' if photometric_rgb else ''})")
    if arr.ndim == 3 and not 0 <= band < arr.shape[2]:
        raise InputError(path, None, "band", f"band {band} of a raster with {arr.shape[2]} bands")
    if transform is not None:
        raise InputError(path, None, "ModelTransformationTag", "a DEM must be a north-up grid (rotated raster)")
    z = arr if arr.ndim == 2 else arr[..., band]
    z = z.astype(np.float32 if z.dtype.itemsize <= 4 else np.float64)
    if nodata is not None and np.isfinite(nodata):
        z[z == z.dtype.type(nodata)] = np.nan  # nodata as the raster's own type stores it
    beyond = np.abs(z) > limits.MAX_COORDINATE  # NaN (no data) compares False; ±inf is beyond
    if beyond.any():
        r, c = (int(v) for v in np.argwhere(beyond)[0])
        raise InputError(path, None, "file", f"height {float(z[r, c])!r} at row {r}, column {c} is beyond "
                         f"±{limits.MAX_COORDINATE:g} (a no-data value must be declared as GDAL_NODATA)")
    return DEM(z=z, x_min=g.x_min, y_max=g.y_max, dx=g.dx, dy=g.dy), g


def read_image(path, max_pixels: int = limits.MAX_PHOTO_PIXELS) -> np.ndarray:
    """Any photo (JPEG, PNG, TIFF incl. JPEG-in-TIFF) as ``(H, W)`` / ``(H, W, C)`` RGB array.

    Only a regular file of at most ``limits.MAX_BYTES["photo"]`` bytes is read, and only a
    raster of at most ``max_pixels`` pixels (and ``limits.MAX_IMAGE_SIDE`` per side) is decoded
    (Pillow's decompression-bomb check is not relied on).  Every failure is an
    ``InputError(path, None, "file", …)``.
    """
    path = os.fspath(path)
    limits.check_regular_file(path, limits.MAX_BYTES["photo"], "image file not found")
    if path.lower().endswith((".tif", ".tiff")):
        import tifffile
        try:
            tif = tifffile.TiffFile(path)
        except Exception as e:  # noqa: BLE001
            raise InputError(path, None, "file", f"not a readable image ({type(e).__name__}: {e})") from None
        with tif:
            return _read_pixels(path, tif, min(limits.MAX_RASTER_BYTES, 8 * max_pixels))
    from PIL import Image as PILImage
    try:
        with warnings.catch_warnings(), PILImage.open(path) as im:
            warnings.simplefilter("ignore", PILImage.DecompressionBombWarning)  # the limit is ours
            W, H = im.size
            if not (1 <= W <= limits.MAX_IMAGE_SIDE and 1 <= H <= limits.MAX_IMAGE_SIDE) or W * H > max_pixels:
                raise InputError(path, None, "file", f"image of {W} × {H} pixels exceeds the limit of "
                                 f"{max_pixels} pixels ({limits.MAX_IMAGE_SIDE} per side)")
            if im.mode not in ("L", "RGB", "RGBA", "I;16", "F", "I"):
                im = im.convert("RGB")
            return np.asarray(im)
    except InputError:
        raise
    except PILImage.DecompressionBombError as e:
        raise InputError(path, None, "file", f"image exceeds the decompression-bomb limit ({e})") from None
    except MemoryError:
        raise InputError(path, None, "file", "image too large to decode in memory") from None
    except Exception as e:  # noqa: BLE001 - decoders raise OSError, ValueError, SyntaxError, …
        raise InputError(path, None, "file", f"not a readable image ({type(e).__name__}: {e})") from None


# ------------------------------------------------------------------------------ writing
def world_file_numbers(x_min, y_max, dx, dy) -> list[float]:
    """The six ESRI world-file numbers: dx, 0, 0, −dy, centre of the upper-left pixel (X, Y)."""
    return [float(v) for v in (dx, 0.0, 0.0, -dy, x_min + 0.5 * dx, y_max - 0.5 * dy)]


def world_file_text(x_min, y_max, dx, dy) -> str:
    """ESRI world file text of :func:`world_file_numbers` (10 decimals, one number a line)."""
    return "".join(f"{v:.10f}\n" for v in world_file_numbers(x_min, y_max, dx, dy))


def _world_path(path) -> str:
    base, ext = os.path.splitext(os.fspath(path))
    ext = ext.lower()
    wext = {".tif": ".tfw", ".tiff": ".tfw", ".png": ".pgw", ".jpg": ".jgw", ".jpeg": ".jgw"}.get(ext, ".wld")
    return base + wext


def write_world_file(path, x_min, y_max, dx, dy, wkt: str | None = None) -> list[str]:
    """Write the world file (and ``.prj`` if ``wkt``) beside raster ``path``; returns the paths."""
    files = {_world_path(path): world_file_text(x_min, y_max, dx, dy)}
    if wkt:
        files[os.path.splitext(os.fspath(path))[0] + ".prj"] = wkt.strip() + "\n"
    return write_files_atomically(files)


def _nodata_text(nodata) -> str:
    v = float(nodata)
    if np.isnan(v):
        return "nan"
    return repr(int(v)) if v == int(v) else repr(v)


def write_geotiff(path, array, x_min, y_max, dx, dy, epsg=None, nodata=None, geokeys=None, *,
                  wkt: str | None = None, world_file: bool = True, prj: bool = True, shape=None,
                  dtype=None, tile: int | None = None, compression: str | None = "zlib") -> list[str]:
    """Write a north-up GeoTIFF (pixel-is-area) with optional world file and ``.prj``.

    Parameters
    ----------
    path : str or os.PathLike
    array : (H, W) or (H, W, C) ndarray, or an iterable of tiles
        An iterable must yield ``(tile, tile[, C])`` arrays (edge tiles may be smaller) in row-
        major tile order and needs ``shape``, ``dtype`` and ``tile``: the raster is streamed to
        disk and never held in memory.
    x_min, y_max, dx, dy : float
        Upper-left corner and pixel size (see :class:`engine.geometry.collinearity.DEM`).
    epsg : int, optional
        CRS when ``geokeys`` is not given (minimal GeoKey directory).
    nodata : float, optional
        Written as ``GDAL_NODATA``.
    geokeys : dict, optional
        :attr:`GeoRef.geokeys` of a source raster (copied verbatim, raster type set to area).
    wkt : str, optional
        ``.prj`` content; default :func:`wkt_for` (``epsg``, ``geokeys``).
    tile : int, optional
        TIFF tile size (multiple of 16); default stripes for arrays, required for iterables.
    compression : str or None
        tifffile compression (``"zlib"`` = Deflate, no extra package needed).

    Returns
    -------
    list of str
        Paths written (``.tif`` first).  The TIFF goes to a temporary file that is renamed
        only when complete.
    """
    import tifffile

    path = os.fspath(path)
    if isinstance(array, np.ndarray):
        shape, dtype = array.shape, array.dtype
        data = array
    else:
        if shape is None or dtype is None or tile is None:
            raise ValueError("streaming write needs shape, dtype and tile")
        data = iter(array)
    shape = tuple(int(s) for s in shape)
    dtype = np.dtype(dtype)
    if geokeys is None and epsg is not None:
        geokeys = _minimal_geokeys(epsg)
    tags = [(_T_PIXSCALE, "d", 3, (float(dx), float(dy), 0.0)),
            (_T_TIEPOINT, "d", 6, (0.0, 0.0, 0.0, float(x_min), float(y_max), 0.0))]
    if geokeys is not None:
        d = _as_area_directory(geokeys["directory"])
        tags.append((_T_GEOKEYS, "H", len(d), tuple(d)))
        if geokeys.get("double"):
            tags.append((_T_GEODOUBLE, "d", len(geokeys["double"]), tuple(geokeys["double"])))
        if geokeys.get("ascii"):
            s = geokeys["ascii"]
            tags.append((_T_GEOASCII, "s", 0, s))
    if nodata is not None:
        tags.append((_T_NODATA, "s", 0, _nodata_text(nodata)))
    photometric = "rgb" if (len(shape) == 3 and shape[2] in (3, 4) and dtype in (np.uint8, np.uint16)) else \
        "minisblack"
    kw = dict(shape=shape, dtype=dtype, photometric=photometric, extratags=tags, compression=compression)
    if compression:
        # zlib releases the GIL: tiles/strips are compressed in worker threads while the next
        # tile is computed (tifffile uses one thread unless imagecodecs is installed)
        kw["maxworkers"] = max(1, min(4, os.cpu_count() or 1))
    if len(shape) == 3 and photometric == "minisblack":
        kw["planarconfig"] = "contig"
    if photometric == "rgb" and shape[2] == 4:
        kw["extrasamples"] = ("unassalpha",)
    if tile is not None:
        kw["tile"] = (int(tile), int(tile))
    folder, name = os.path.split(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        tifffile.imwrite(tmp, data, **kw)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    written = [path]
    if wkt is None and prj:
        wkt = wkt_for(epsg, geokeys)
    if world_file or (prj and wkt):
        side = {}
        if world_file:
            side[_world_path(path)] = world_file_text(x_min, y_max, dx, dy)
        if prj and wkt:
            side[os.path.splitext(path)[0] + ".prj"] = wkt.strip() + "\n"
        written += write_files_atomically(side)
    return written


def _to_uint8_preview(array, valid=None) -> np.ndarray:
    a = np.asarray(array)
    if a.dtype == np.uint8:
        return a
    f = a.astype(np.float64)
    m = np.isfinite(f) if valid is None else (valid[..., None] if f.ndim == 3 else valid) & np.isfinite(f)
    if not m.any():
        return np.zeros(a.shape, np.uint8)
    lo, hi = np.percentile(f[m], [1, 99])
    if hi <= lo:
        hi = lo + 1.0
    return np.clip(np.round((np.nan_to_num(f, nan=lo) - lo) / (hi - lo) * 255.0), 0, 255).astype(np.uint8)


def write_png_preview(path, array, valid=None, max_size: int | None = 2048, x_min=None, y_max=None,
                      dx=None, dy=None) -> list[str]:
    """PNG preview of a raster (8-bit, percentile-stretched if not uint8, transparent no-data).

    ``valid`` ``(H, W)`` bool sets the alpha channel; ``max_size`` downsamples (stride) so the
    larger side is at most that.  With ``x_min, y_max, dx, dy`` a ``.pgw`` world file is written
    for the (possibly downsampled) preview.
    """
    from io import BytesIO

    from PIL import Image as PILImage

    a = np.asarray(array)
    step = 1
    if max_size is not None and max(a.shape[:2]) > max_size:
        step = int(np.ceil(max(a.shape[:2]) / max_size))
        a = a[::step, ::step]
        valid = None if valid is None else np.asarray(valid)[::step, ::step]
    img = _to_uint8_preview(a, valid)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if valid is not None:
        alpha = np.where(valid, 255, 0).astype(np.uint8)
        img = np.dstack([img[..., :3] if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2), alpha])
    buf = BytesIO()
    PILImage.fromarray(img).save(buf, format="PNG")
    files = {os.fspath(path): buf.getvalue()}
    if x_min is not None:
        files[_world_path(path)] = world_file_text(x_min, y_max, dx * step, dy * step)
    return write_files_atomically(files)


def iter_tiles(array: np.ndarray, tile: int) -> Iterable[np.ndarray]:
    """Row-major tiles of ``array`` (helper for streaming writes)."""
    H, W = array.shape[:2]
    for r in range(0, H, tile):
        for c in range(0, W, tile):
            yield array[r:r + tile, c:c + tile]
