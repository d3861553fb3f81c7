"""Photos as input: EXIF metadata, initial cameras, and GPS positions in a local frame.

What this module does
---------------------
* :func:`read_exif` reads the tags a photogrammetric project needs (make, model, focal length,
  35 mm equivalent, focal-plane resolution, orientation, GPS, date) with Pillow — it never
  parses JPEG markers itself.
* :func:`initial_camera` turns them into a :class:`~engine.geometry.camera.Camera` with an approximate
  principal distance in pixels and the principal point at the image centre.
* :func:`group_cameras` groups photos that share one interior orientation.
* Geodesy on the WGS84 ellipsoid, implemented here (no pyproj): geodetic ↔ ECEF ↔ local ENU
  (:func:`gps_to_local`, :func:`local_to_gps`) and UTM with the Krüger series to 6th order in
  the third flattening n (:func:`utm_forward`, :func:`utm_inverse`, better than 1 mm within a
  zone; Karney 2011, "Transverse Mercator with an accuracy of a few nanometers", eqs. 35–36).
* :func:`images_from_exif` builds a :class:`~engine.project.Project` from a folder of photos,
  the GPS positions becoming projection-centre observations ``Image.X0`` / ``Image.sigma_X0``.

Pixel frame and the EXIF orientation tag
----------------------------------------
The engine's pixel frame is the **stored raster** (what ``PIL.Image.open(p).size`` reports, with
the EXIF orientation *not* applied): u right along the stored rows, v down, origin at the
top-left corner of the stored image.  Viewers rotate photos whose orientation tag is not 1
(e.g. iPhone portrait shots carry 6, "rotate 90° CW to display"); points measured in such a
rotated view must be mapped back with :func:`display_to_raster` before they are used.  The
camera returned by :func:`initial_camera` always has the raster's width and height.
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError
from ..project import Image, Project
from . import limits

__all__ = [
    "ExifInfo", "read_exif", "initial_camera", "group_cameras", "camera_key",
    "SENSOR_WIDTH_MM", "DEFAULT_SIGMA_GPS", "WGS84_A", "WGS84_F",
    "geodetic_to_ecef", "ecef_to_geodetic", "ecef_to_enu", "enu_to_ecef",
    "gps_to_local", "local_to_gps", "utm_zone", "utm_forward", "utm_inverse",
    "raster_to_display", "display_to_raster", "images_from_exif", "IMAGE_EXTENSIONS",
]

#: σ of a GPS position (east, north, up) in metres when the EXIF gives no accuracy: a phone
#: or consumer-drone single-frequency GNSS fix (a few metres horizontally, twice that in height).
DEFAULT_SIGMA_GPS = (5.0, 5.0, 10.0)

#: File suffixes :func:`images_from_exif` picks up in a folder (case-insensitive).
#: the photo formats every part of the engine takes (SfM, EXIF, the photo loader, folder import),
#: matched case-insensitively: the one list (COLMAP's readers and Pillow read all of them)
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".ppm", ".pgm")

# ------------------------------------------------------------------------------ sensor table
#: Sensor width (the long side of the active area) in mm, keyed by the **lower-case**
#: ``(Make, Model)`` EXIF strings with surrounding blanks / NULs removed.  Policy: only
#: cameras whose width is published by the manufacturer or a standard reference; the
#: source is given per entry.  "OpenSfM" = mapillary/OpenSfM ``opensfm/data/sensor_data.json``
#: (BSD), "dpreview" = the dpreview.com specification page of the camera.  Pass your own
#: ``sensor_db`` (same key form) to :func:`initial_camera` to extend or override it.
SENSOR_WIDTH_MM: dict[tuple[str, str], float] = {
    # --- cameras of the test data sets (/work/shared/data) -----------------------------
    # sceaux_castle: 1/2.5" type sensor, 5.75 × 4.31 mm (dpreview; OpenSfM uses 5.75 for 1/2.5")
    ("eastman kodak company", "kodak z612 zoom digital camera"): 5.75,
    # odm_test_data_drone_gcp: DJI Phantom 3 (FC350 = Inspire 1 X3 / P3 camera, FC300X = P3
    # Professional/Advanced), 1/2.3" Sony sensor 6.17 × 4.55 mm (DJI spec sheet: 1/2.3" CMOS)
    ("dji", "fc350"): 6.17,
    ("dji", "fc300x"): 6.17,
    # monstree_subset: Apple iPhone 7 — deliberately NOT listed: Apple publishes only
    # 3.99 mm / 28 mm-equivalent, no sensor width, so the 35 mm equivalent is used.
    # opensfm_berlin / lund are iPhone 4S photos whose EXIF lacks Make/Model; entry kept for
    # complete files: 4.57 mm (OpenSfM "Apple iPhone 4S")
    ("apple", "iphone 4s"): 4.57,
    # gtsam_balbianello: Canon EOS 500D = Rebel T1i, APS-C 22.3 × 14.9 mm (OpenSfM "Canon EOS 500D", dpreview)
    ("canon", "canon eos rebel t1i"): 22.3,
    ("canon", "canon eos 500d"): 22.3,
    # --- common cameras -----------------------------------------------------------------
    ("canon", "canon eos 5d mark ii"): 36.0,       # full frame (OpenSfM, dpreview)
    ("canon", "canon eos 5d mark iii"): 36.0,      # full frame (OpenSfM, dpreview)
    ("canon", "canon eos 7d"): 22.3,               # APS-C (OpenSfM)
    ("nikon corporation", "nikon d800"): 35.9,     # full frame 35.9 × 24.0 (dpreview)
    ("nikon corporation", "nikon d90"): 23.6,      # DX 23.6 × 15.8 (dpreview)
    ("sony", "ilce-7rm2"): 35.9,                   # Sony α7R II, 35.9 × 24.0 (Sony spec)
    ("sony", "dsc-rx100"): 13.2,                   # 1" type 13.2 × 8.8 (dpreview)
    ("dji", "fc330"): 6.17,                        # Phantom 4, 1/2.3" (DJI spec)
    ("dji", "fc220"): 6.17,                        # Mavic Pro, 1/2.3" (DJI spec)
    ("dji", "fc6310"): 13.2,                       # Phantom 4 Pro, 1" 13.2 × 8.8 (DJI spec)
    ("dji", "fc6310s"): 13.2,                      # Phantom 4 Pro V2.0, 1" (DJI spec)
    ("dji", "fc6310r"): 13.2,                      # Phantom 4 RTK, 1" (DJI spec)
    ("hasselblad", "l1d-20c"): 13.2,               # Mavic 2 Pro, 1" (DJI spec)
    ("dji", "fc3170"): 6.4,                        # Mavic Air 2, 1/2" type 6.4 × 4.8 nominal (DJI spec: 1/2")
    ("gopro", "hero4 black"): 6.17,                # 1/2.3" (GoPro spec)
    ("apple", "iphone 6"): 4.89,                   # OpenSfM "Apple iPhone 6"
}

# EXIF FocalPlaneResolutionUnit → millimetres per unit (2 inch is the EXIF default).
_UNIT_MM = {1: 25.4, 2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}


# =============================================================================== EXIF reading
@dataclass
class ExifInfo:
    """The EXIF tags of one photo that a photogrammetric project uses.

    Attributes
    ----------
    path : str
        Path as opened.
    file : str
        Base name of the file.
    make, model : str
        EXIF Make / Model with surrounding blanks and NULs removed ("" when absent).
    width, height : int
        Size of the stored raster in pixels (from the image itself).
    exif_width, exif_height : int or None
        ``PixelXDimension`` / ``PixelYDimension`` of the Exif IFD (may disagree with the raster,
        e.g. swapped or left over from the original after a resize).
    orientation : int
        EXIF orientation tag 1–8 (1 when absent).
    focal_mm, focal_35mm : float or None
        ``FocalLength`` (mm) and ``FocalLengthIn35mmFilm`` (mm).
    focal_plane_xres, focal_plane_yres : float or None
        ``FocalPlaneX/YResolution``: pixels (of the EXIF pixel dimensions) per unit.
    focal_plane_unit : int or None
        ``FocalPlaneResolutionUnit`` (2 inch, 3 cm, 4 mm, 5 µm).
    lat, lon : float or None
        GPS latitude / longitude in degrees, north / east positive.
    alt : float or None
        GPS altitude in metres, negative below the reference (``GPSAltitudeRef`` = 1).
    dop : float or None
        ``GPSDOP``.
    h_error : float or None
        ``GPSHPositioningError`` in metres (written by iPhones).
    datetime : str or None
        ``DateTimeOriginal`` (else ``DateTime``), ``"YYYY:MM:DD HH:MM:SS"``.
    """

    path: str
    file: str
    make: str = ""
    model: str = ""
    width: int = 0
    height: int = 0
    exif_width: int | None = None
    exif_height: int | None = None
    orientation: int = 1
    focal_mm: float | None = None
    focal_35mm: float | None = None
    focal_plane_xres: float | None = None
    focal_plane_yres: float | None = None
    focal_plane_unit: int | None = None
    lat: float | None = None
    lon: float | None = None
    alt: float | None = None
    dop: float | None = None
    h_error: float | None = None
    datetime: str | None = None

    @property
    def has_gps(self) -> bool:
        return self.lat is not None and self.lon is not None


def _text(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bytes):
        v = v.decode("latin-1", "replace")
    return str(v).strip().strip("\x00").strip()


def _num(v) -> float | None:
    """A finite float from an EXIF value (rational, int, 1-tuple); None otherwise."""
    if v is None:
        return None
    if isinstance(v, (tuple, list)):
        if len(v) != 1:
            return None
        v = v[0]
    try:
        x = float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return x if math.isfinite(x) else None


def _pos(v) -> float | None:
    x = _num(v)
    return x if x is not None and x > 0 else None


def _dms(v) -> float | None:
    """Degrees from an EXIF (deg, min, sec) triple of rationals."""
    if v is None:
        return None
    if not isinstance(v, (tuple, list)):
        return _num(v)
    parts = [_num(a) for a in v]
    if not parts or any(p is None for p in parts):
        return None
    parts = (parts + [0.0, 0.0])[:3]
    return parts[0] + parts[1] / 60.0 + parts[2] / 3600.0


def _ref(v) -> str:
    if isinstance(v, bytes):
        v = v.decode("latin-1", "replace")
    if isinstance(v, int):
        return str(v)
    return _text(v).upper()


def read_exif(path) -> ExifInfo:
    """Read the photogrammetric EXIF tags of one image with Pillow.

    Parameters
    ----------
    path : str or os.PathLike
        An image file Pillow can open (JPEG, TIFF, …).

    Returns
    -------
    ExifInfo
        Absent tags are None ("" for make/model, 1 for the orientation).

    Raises
    ------
    InputError
        ``path: file: ...`` when the file is missing or is not an image Pillow can read.
    """
    from PIL import Image as PILImage, UnidentifiedImageError

    path = os.fspath(path)
    limits.check_regular_file(path, limits.MAX_BYTES["photo"], "image file is missing")
    try:
        with warnings.catch_warnings(), PILImage.open(path) as im:
            warnings.simplefilter("ignore")  # Pillow warns about odd tags and large images
            width, height = im.size
            ex = im.getexif()
            exif_ifd = ex.get_ifd(0x8769)
            gps = ex.get_ifd(0x8825)
    except UnidentifiedImageError:
        raise InputError(path, None, "file", "is not an image file Pillow can read") from None
    except OSError as exc:
        raise InputError(path, None, "file", f"cannot be read ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - corrupt EXIF blocks raise SyntaxError, struct.error, …
        raise InputError(path, None, "file", f"unreadable image or EXIF data ({type(exc).__name__}: {exc})") from None
    if not (1 <= width <= limits.MAX_IMAGE_SIDE and 1 <= height <= limits.MAX_IMAGE_SIDE):
        raise InputError(path, None, "file", f"image size {width} × {height} outside 1..{limits.MAX_IMAGE_SIDE} px")
    try:
        return _exif_info(path, width, height, ex, exif_ifd, gps)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a tag of an unexpected type
        raise InputError(path, None, "file", f"unreadable EXIF data ({type(exc).__name__}: {exc})") from None


def _exif_info(path, width, height, ex, exif_ifd, gps) -> ExifInfo:
    """The :class:`ExifInfo` of the tags read by :func:`read_exif`; implausible values (beyond
    :data:`EXIF_RANGES`) are ignored like absent tags."""
    info = ExifInfo(path=path, file=os.path.basename(path), width=int(width), height=int(height))
    info.make = _text(ex.get(0x010F))
    info.model = _text(ex.get(0x0110))
    o = _num(ex.get(0x0112))
    info.orientation = int(o) if o is not None and int(o) in range(1, 9) else 1
    ew, eh = _within("pixels", _pos(exif_ifd.get(0xA002))), _within("pixels", _pos(exif_ifd.get(0xA003)))
    info.exif_width = int(ew) if ew else None
    info.exif_height = int(eh) if eh else None
    info.focal_mm = _within("focal_mm", _pos(exif_ifd.get(0x920A)))
    info.focal_35mm = _within("focal_mm", _pos(exif_ifd.get(0xA405)))
    info.focal_plane_xres = _within("resolution", _pos(exif_ifd.get(0xA20E)))
    info.focal_plane_yres = _within("resolution", _pos(exif_ifd.get(0xA20F)))
    u = _num(exif_ifd.get(0xA210))
    info.focal_plane_unit = int(u) if u is not None and u in (1, 2, 3, 4, 5) else None
    dt = _text(exif_ifd.get(0x9003)) or _text(ex.get(0x0132))
    info.datetime = dt or None

    if gps:
        lat, lon = _dms(gps.get(2)), _dms(gps.get(4))
        if lat is not None and lon is not None and abs(lat) <= 90 and abs(lon) <= 180:
            if _ref(gps.get(1)) == "S":
                lat = -lat
            if _ref(gps.get(3)) == "W":
                lon = -lon
            info.lat, info.lon = lat, lon
        alt = _num(gps.get(6))
        if alt is not None and abs(alt) <= EXIF_RANGES["altitude"][1]:
            ref = gps.get(5)
            if isinstance(ref, (bytes, bytearray)):
                ref = ref[0] if len(ref) else 0
            info.alt = -abs(alt) if _num(ref) == 1 else alt
        info.dop = _within("accuracy", _pos(gps.get(11)))
        info.h_error = _within("accuracy", _pos(gps.get(31)))
    return info


#: Accepted ranges of EXIF values (outside: ignored like an absent tag): pixel dimensions,
#: focal lengths [mm], focal-plane resolution [pixels per unit], |GPS altitude| [m], GPS DOP
#: and horizontal error [m] (they become σ of the position)
EXIF_RANGES = {"pixels": (1, limits.MAX_IMAGE_SIDE), "focal_mm": (0.1, 1e4), "resolution": (1e-3, 1e7),
               "altitude": (0, 1e5), "accuracy": (1e-3, 1e4)}


def _within(kind: str, x: float | None) -> float | None:
    lo, hi = EXIF_RANGES[kind]
    return x if x is not None and lo <= x <= hi else None


# ============================================================================ initial camera
def _sensor_lookup(exif: ExifInfo, sensor_db) -> float | None:
    key = (_text(exif.make).lower(), _text(exif.model).lower())
    if sensor_db is not None:
        db = {(str(k[0]).strip().lower(), str(k[1]).strip().lower()): float(v)
              for k, v in sensor_db.items()}
        if key in db:
            return db[key]
    return SENSOR_WIDTH_MM.get(key)


def _focal_plane_px_per_mm(exif: ExifInfo) -> float | None:
    """Pixels of the *stored raster* per mm on the sensor, from FocalPlaneXResolution."""
    res = exif.focal_plane_xres
    if res is None:
        return None
    unit = _UNIT_MM.get(exif.focal_plane_unit if exif.focal_plane_unit is not None else 2)
    if unit is None:
        return None
    px_per_mm = res / unit
    # The resolution refers to the EXIF pixel dimensions: rescale to the raster.
    if exif.exif_width and exif.exif_height:
        px_per_mm *= max(exif.width, exif.height) / max(exif.exif_width, exif.exif_height)
    return px_per_mm


def initial_camera(exif: ExifInfo, sensor_db=None, camera_id: str | None = None) -> tuple[Camera, str]:
    """Approximate interior orientation of a photo from its EXIF.

    The principal distance in pixels comes from the first source that applies:

    ``"focal_plane"``
        ``f_px = FocalLength · FocalPlaneXResolution`` (per mm, rescaled from the EXIF pixel
        dimensions to the raster).  Rejected as implausible when the implied sensor width is
        outside 1–100 mm, or disagrees by more than 25 % with the sensor table or with the
        35 mm equivalent (resized photos often keep the original's resolution tags).
    ``"sensor_table"``
        ``f_px = FocalLength / sensor_width · max(W, H)`` with the width from ``sensor_db`` or
        :data:`SENSOR_WIDTH_MM`.
    ``"35mm"``
        ``f_px = FocalLengthIn35mmFilm / 36 · max(W, H)`` (the long side of a 36 × 24 mm frame).
    ``"default"``
        ``f_px = 1.2 · max(W, H)`` (a normal lens, ≈ 50° horizontal field of view).

    Parameters
    ----------
    exif : ExifInfo
    sensor_db : dict, optional
        ``{(make, model): sensor_width_mm}``, consulted before the built-in table.
    camera_id : str, optional
        Id of the camera; default :func:`camera_key` of ``exif``.

    Returns
    -------
    camera : Camera
        Raster width/height, ``f`` in px, principal point at the image centre ``(W/2, H/2)``,
        no distortion, ``pixel_size_mm`` when a sensor width is known.
    source : str
        One of ``"focal_plane"``, ``"sensor_table"``, ``"35mm"``, ``"default"``.
    """
    W, H = int(exif.width), int(exif.height)
    if W <= 0 or H <= 0:
        raise InputError(exif.path, None, "file", "image has no pixels")
    long_side = float(max(W, H))
    sensor_w = _sensor_lookup(exif, sensor_db)
    f35 = exif.focal_35mm / 36.0 * long_side if exif.focal_35mm else None
    f_px, source, pixel_mm = None, "default", None

    ppm = _focal_plane_px_per_mm(exif)
    if ppm is not None and exif.focal_mm:
        implied_w = long_side / ppm
        ok = 1.0 <= implied_w <= 100.0
        if ok and sensor_w is not None and abs(implied_w / sensor_w - 1.0) > 0.25:
            ok = False
        cand = exif.focal_mm * ppm
        if ok and f35 is not None and abs(cand / f35 - 1.0) > 0.25:
            ok = False
        if ok:
            f_px, source, pixel_mm = cand, "focal_plane", 1.0 / ppm
    if f_px is None and sensor_w is not None and exif.focal_mm:
        f_px, source, pixel_mm = exif.focal_mm / sensor_w * long_side, "sensor_table", sensor_w / long_side
    if f_px is None and f35 is not None:
        f_px, source = f35, "35mm"
    if f_px is None:
        f_px, source = 1.2 * long_side, "default"
    cam = Camera(id=camera_id or camera_key(exif), width=W, height=H, f=float(f_px),
                 cx=W / 2.0, cy=H / 2.0, pixel_size_mm=pixel_mm)
    return cam, source


def camera_key(exif: ExifInfo) -> str:
    """Camera id of a photo: ``"<make> <model> <focal>mm <W>x<H>"`` (blanks collapsed).

    Photos with the same key share one :class:`~engine.geometry.camera.Camera`.
    """
    name = " ".join(f"{exif.make} {exif.model}".split()) or "unknown"
    focal = f"{exif.focal_mm:.4g}mm" if exif.focal_mm else "f?"
    return f"{name} {focal} {exif.width}x{exif.height}"


def group_cameras(exifs) -> dict[str, list[ExifInfo]]:
    """Group photos by camera: same make, model, focal length and raster size.

    Parameters
    ----------
    exifs : iterable of ExifInfo

    Returns
    -------
    dict
        :func:`camera_key` → list of the :class:`ExifInfo` in input order (keys in order of
        first appearance).
    """
    groups: dict[str, list[ExifInfo]] = {}
    for e in exifs:
        groups.setdefault(camera_key(e), []).append(e)
    return groups


# ============================================================================== orientation
def raster_to_display(uv, orientation: int, width: int, height: int) -> np.ndarray:
    """Map stored-raster pixel coordinates to the coordinates of the displayed (rotated) photo.

    Parameters
    ----------
    uv : array_like, shape (N, 2)
        Pixel coordinates in the stored raster (corner origin).
    orientation : int
        EXIF orientation 1–8.
    width, height : int
        Size of the stored raster.

    Returns
    -------
    ndarray, shape (N, 2)
        Pixel coordinates in the image as a viewer shows it (size ``H × W`` for 5–8).
    """
    uv = np.asarray(uv, dtype=float)
    u, v = uv[..., 0], uv[..., 1]
    W, H = float(width), float(height)
    table = {1: (u, v), 2: (W - u, v), 3: (W - u, H - v), 4: (u, H - v),
             5: (v, u), 6: (H - v, u), 7: (H - v, W - u), 8: (v, W - u)}
    if orientation not in table:
        raise ValueError(f"EXIF orientation must be 1..8, got {orientation!r}")
    a, b = table[orientation]
    return np.stack([a, b], axis=-1)


def display_to_raster(uv, orientation: int, width: int, height: int) -> np.ndarray:
    """Inverse of :func:`raster_to_display` (``width``, ``height`` of the stored raster)."""
    uv = np.asarray(uv, dtype=float)
    a, b = uv[..., 0], uv[..., 1]
    W, H = float(width), float(height)
    table = {1: (a, b), 2: (W - a, b), 3: (W - a, H - b), 4: (a, H - b),
             5: (b, a), 6: (b, H - a), 7: (W - b, H - a), 8: (W - b, a)}
    if orientation not in table:
        raise ValueError(f"EXIF orientation must be 1..8, got {orientation!r}")
    u, v = table[orientation]
    return np.stack([u, v], axis=-1)


# =================================================================================== geodesy
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
_E2 = WGS84_F * (2.0 - WGS84_F)


def geodetic_to_ecef(lat_deg, lon_deg, h) -> np.ndarray:
    """WGS84 latitude/longitude (degrees) and ellipsoidal height (m) → ECEF ``(N, 3)`` metres."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    h = np.asarray(h, dtype=float)
    sl, cl = np.sin(lat), np.cos(lat)
    N = WGS84_A / np.sqrt(1.0 - _E2 * sl * sl)
    return np.stack([(N + h) * cl * np.cos(lon), (N + h) * cl * np.sin(lon),
                     (N * (1.0 - _E2) + h) * sl], axis=-1)


def ecef_to_geodetic(xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF ``(..., 3)`` → (lat°, lon°, h m) on WGS84 (fixed-point iteration, < 1e-9 m)."""
    xyz = np.asarray(xyz, dtype=float)
    X, Y, Z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(X, Y)
    lon = np.arctan2(Y, X)
    lat = np.arctan2(Z, p * (1.0 - _E2))
    for _ in range(10):
        sl = np.sin(lat)
        N = WGS84_A / np.sqrt(1.0 - _E2 * sl * sl)
        lat = np.arctan2(Z + _E2 * N * sl, p)
    sl, cl = np.sin(lat), np.cos(lat)
    N = WGS84_A / np.sqrt(1.0 - _E2 * sl * sl)
    # height, robust near the poles
    h = np.where(cl > 1e-3, p / np.maximum(cl, 1e-300) - N, np.abs(Z) / np.maximum(np.abs(sl), 1e-300) - N * (1 - _E2))
    return np.degrees(lat), np.degrees(lon), h


def _enu_rotation(lat_deg: float, lon_deg: float) -> np.ndarray:
    """Rows: east, north, up unit vectors in ECEF at the given origin."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


def ecef_to_enu(xyz, origin) -> np.ndarray:
    """ECEF ``(N, 3)`` → local east-north-up metres at ``origin = (lat°, lon°, h)``."""
    o = geodetic_to_ecef(*origin)
    return (np.asarray(xyz, dtype=float) - o) @ _enu_rotation(origin[0], origin[1]).T


def enu_to_ecef(enu, origin) -> np.ndarray:
    """Inverse of :func:`ecef_to_enu`."""
    o = geodetic_to_ecef(*origin)
    return np.asarray(enu, dtype=float) @ _enu_rotation(origin[0], origin[1]) + o


def gps_to_local(lat, lon, alt, origin=None) -> tuple[np.ndarray, tuple[float, float, float]]:
    """WGS84 positions → local ENU metres (geodetic → ECEF → east, north, up).

    Parameters
    ----------
    lat, lon : array_like
        Degrees (north, east positive).
    alt : array_like
        Ellipsoidal height in metres (EXIF altitude is nominally above sea level; the ≈ tens of
        metres geoid separation is a common offset of all photos and is not modelled).
    origin : (lat°, lon°, h), optional
        Origin of the local frame; default the mean of the given positions.

    Returns
    -------
    enu : ndarray, shape (N, 3)
        East, north, up in metres (a right-handed frame tangent to the ellipsoid at the origin).
    origin : tuple of float
    """
    lat = np.atleast_1d(np.asarray(lat, dtype=float))
    lon = np.atleast_1d(np.asarray(lon, dtype=float))
    alt = np.atleast_1d(np.asarray(alt, dtype=float))
    if origin is None:
        origin = (float(np.mean(lat)), float(np.mean(lon)), float(np.mean(alt)))
    origin = tuple(float(a) for a in origin)
    return ecef_to_enu(geodetic_to_ecef(lat, lon, alt), origin), origin


def local_to_gps(enu, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`gps_to_local`: ENU ``(N, 3)`` → (lat°, lon°, h)."""
    return ecef_to_geodetic(enu_to_ecef(np.atleast_2d(np.asarray(enu, dtype=float)), origin))


# ----------------------------------------------------------------------------------- UTM
_N = WGS84_F / (2.0 - WGS84_F)
_n = _N
_A_RECT = WGS84_A / (1.0 + _n) * (1.0 + _n**2 / 4.0 + _n**4 / 64.0 + _n**6 / 256.0)
_ALPHA = (
    _n / 2 - 2 * _n**2 / 3 + 5 * _n**3 / 16 + 41 * _n**4 / 180 - 127 * _n**5 / 288 + 7891 * _n**6 / 37800,
    13 * _n**2 / 48 - 3 * _n**3 / 5 + 557 * _n**4 / 1440 + 281 * _n**5 / 630 - 1983433 * _n**6 / 1935360,
    61 * _n**3 / 240 - 103 * _n**4 / 140 + 15061 * _n**5 / 26880 + 167603 * _n**6 / 181440,
    49561 * _n**4 / 161280 - 179 * _n**5 / 168 + 6601661 * _n**6 / 7257600,
    34729 * _n**5 / 80640 - 3418889 * _n**6 / 1995840,
    212378941 * _n**6 / 319334400,
)
_BETA = (
    _n / 2 - 2 * _n**2 / 3 + 37 * _n**3 / 96 - _n**4 / 360 - 81 * _n**5 / 512 + 96199 * _n**6 / 604800,
    _n**2 / 48 + _n**3 / 15 - 437 * _n**4 / 1440 + 46 * _n**5 / 105 - 1118711 * _n**6 / 3870720,
    17 * _n**3 / 480 - 37 * _n**4 / 840 - 209 * _n**5 / 4480 + 5569 * _n**6 / 90720,
    4397 * _n**4 / 161280 - 11 * _n**5 / 504 - 830251 * _n**6 / 7257600,
    4583 * _n**5 / 161280 - 108847 * _n**6 / 3991680,
    20648693 * _n**6 / 638668800,
)
_K0 = 0.9996
_FE = 500000.0
_FN_SOUTH = 10000000.0
_ECC = math.sqrt(_E2)


def utm_zone(lon_deg: float) -> int:
    """Standard UTM zone number 1–60 of a longitude (Norway/Svalbard exceptions ignored)."""
    return int(math.floor((float(lon_deg) + 180.0) / 6.0)) % 60 + 1


def _central_meridian(zone: int) -> float:
    if not 1 <= int(zone) <= 60:
        raise ValueError(f"UTM zone must be 1..60, got {zone!r}")
    return -183.0 + 6.0 * int(zone)


def utm_forward(lat_deg, lon_deg, zone: int, north: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 latitude/longitude (degrees) → UTM easting, northing (m) in ``zone``.

    Krüger series to order n⁶ (Karney 2011, eq. 35): sub-millimetre within ±4° of the
    central meridian and still mm-accurate far outside the zone.  ``north=False`` adds the
    10 000 km false northing of the southern hemisphere.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    dlon = np.radians(np.asarray(lon_deg, dtype=float) - _central_meridian(zone))
    t = np.sinh(np.arctanh(np.sin(lat)) - _ECC * np.arctanh(_ECC * np.sin(lat)))
    xi_p = np.arctan2(t, np.cos(dlon))
    eta_p = np.arctanh(np.sin(dlon) / np.sqrt(1.0 + t * t))
    xi, eta = xi_p.copy(), eta_p.copy()
    for j, a in enumerate(_ALPHA, start=1):
        xi = xi + a * np.sin(2 * j * xi_p) * np.cosh(2 * j * eta_p)
        eta = eta + a * np.cos(2 * j * xi_p) * np.sinh(2 * j * eta_p)
    E = _FE + _K0 * _A_RECT * eta
    N = _K0 * _A_RECT * xi + (0.0 if north else _FN_SOUTH)
    return E, N


def utm_inverse(E, N, zone: int, north: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """UTM easting, northing (m) in ``zone`` → WGS84 latitude, longitude (degrees).

    Krüger series to order n⁶ (Karney 2011, eq. 36) and Newton iteration for the conformal
    → geodetic latitude.
    """
    xi = (np.asarray(N, dtype=float) - (0.0 if north else _FN_SOUTH)) / (_K0 * _A_RECT)
    eta = (np.asarray(E, dtype=float) - _FE) / (_K0 * _A_RECT)
    xi_p, eta_p = xi.copy(), eta.copy()
    for j, b in enumerate(_BETA, start=1):
        xi_p = xi_p - b * np.sin(2 * j * xi) * np.cosh(2 * j * eta)
        eta_p = eta_p - b * np.cos(2 * j * xi) * np.sinh(2 * j * eta)
    tau_p = np.sin(xi_p) / np.sqrt(np.sinh(eta_p) ** 2 + np.cos(xi_p) ** 2)
    dlon = np.arctan2(np.sinh(eta_p), np.cos(xi_p))
    # solve tau' = tau·sqrt(1+σ²) - σ·sqrt(1+tau²), σ = sinh(e·atanh(e·tau/sqrt(1+tau²)))
    tau = tau_p.copy()
    for _ in range(8):
        s1 = np.sqrt(1.0 + tau * tau)
        sig = np.sinh(_ECC * np.arctanh(_ECC * tau / s1))
        tp = tau * np.sqrt(1.0 + sig * sig) - sig * s1
        dtau = (tau_p - tp) / np.sqrt(1.0 + tp * tp) * (1.0 + (1.0 - _E2) * tau * tau) / (
            (1.0 - _E2) * s1)
        tau = tau + dtau
    lat = np.degrees(np.arctan(tau))
    lon = np.degrees(dlon) + _central_meridian(zone)
    return lat, lon


# ============================================================================ images_from_exif
def _list_images(folder_or_paths) -> list[str]:
    if isinstance(folder_or_paths, (str, os.PathLike)):
        folder = os.fspath(folder_or_paths)
        if not os.path.isdir(folder):
            if os.path.isfile(folder):
                return [folder]
            raise InputError(folder, None, "file", "folder of images is missing")
        from .masks import without_masks
        names = without_masks(sorted(n for n in os.listdir(folder) if n.lower().endswith(IMAGE_EXTENSIONS)))
        if not names:
            raise InputError(folder, None, "file", f"no photos ({' '.join(IMAGE_EXTENSIONS)}, any case) in the folder")
        return [os.path.join(folder, n) for n in names]
    return [os.fspath(p) for p in folder_or_paths]


def _gps_sigma(e: ExifInfo, default) -> tuple[np.ndarray, str]:
    if e.h_error is not None:
        return np.array([e.h_error, e.h_error, 2.0 * e.h_error]), "GPSHPositioningError"
    if e.dop is not None:
        return np.array([e.dop, e.dop, 2.0 * e.dop]), "GPSDOP"
    return np.array(default, dtype=float), "default"


def images_from_exif(folder_or_paths, frame: str = "enu", origin=None, utm_zone_number=None,
                     utm_north=None, sensor_db=None, sigma_default=DEFAULT_SIGMA_GPS):
    """Build a project from photos: cameras from EXIF groups, GPS as projection-centre observations.

    Parameters
    ----------
    folder_or_paths : str, os.PathLike or iterable of paths
        A folder (its :data:`IMAGE_EXTENSIONS` files, any case, sorted by name) or explicit paths.
    frame : {"enu", "utm"}
        Object frame of ``Image.X0``: local east-north-up metres around ``origin``, or UTM
        easting/northing/height.
    origin : (lat°, lon°, h), optional
        ENU origin; default the mean GPS position of the photos.
    utm_zone_number, utm_north : optional
        UTM zone and hemisphere; default from the mean GPS position.
    sensor_db : dict, optional
        Passed to :func:`initial_camera`.
    sigma_default : (σE, σN, σU)
        σ in metres when the EXIF gives no accuracy (:data:`DEFAULT_SIGMA_GPS`).  Otherwise
        ``GPSHPositioningError`` (m) or else ``GPSDOP`` (read as metres, the OpenSfM
        convention) is σ horizontal and twice it σ vertical.

    Returns
    -------
    project : Project
        One camera per :func:`group_cameras` group (id = :func:`camera_key`), one image per
        photo (id = file name, ``file`` = file name), ``X0`` / ``sigma_X0`` for photos with GPS.
    info : dict
        ``frame`` (the frame definition: ``{"type": "enu", "origin": (lat, lon, h),
        "ellipsoid": "WGS84"}`` or ``{"type": "utm", "zone", "north", ...}``), ``cameras``
        (id → ``{"source", "images"}``), ``exif`` (image id → :class:`ExifInfo`),
        ``sigma_source`` (image id → where σ came from) and ``warnings`` (list of str).
    """
    paths = _list_images(folder_or_paths)
    exifs = [read_exif(p) for p in paths]
    ids = [e.file for e in exifs]
    if len(set(ids)) != len(ids):
        seen = set()
        for e in exifs:
            if e.file in seen:
                raise InputError(e.path, None, "file", f"duplicate image file name {e.file!r}")
            seen.add(e.file)
    project = Project()
    info: dict = {"cameras": {}, "exif": {}, "sigma_source": {}, "warnings": []}
    for key, members in group_cameras(exifs).items():
        cam, source = initial_camera(members[0], sensor_db=sensor_db, camera_id=key)
        project.cameras[key] = cam
        info["cameras"][key] = {"source": source, "images": [m.file for m in members],
                                "orientation": sorted({m.orientation for m in members})}
        if any(m.orientation != 1 for m in members):
            info["warnings"].append(
                f"camera {key!r}: EXIF orientation {info['cameras'][key]['orientation']} — pixel "
                "coordinates refer to the stored raster, not the rotated view")
    gps = [e for e in exifs if e.has_gps]
    alts = [e.alt for e in gps if e.alt is not None]
    mean_alt = float(np.mean(alts)) if alts else 0.0
    if frame not in ("enu", "utm"):
        raise ValueError(f"frame must be 'enu' or 'utm', got {frame!r}")
    if gps:
        lat = np.array([e.lat for e in gps])
        lon = np.array([e.lon for e in gps])
        alt = np.array([e.alt if e.alt is not None else mean_alt for e in gps])
        if frame == "enu":
            xyz, origin = gps_to_local(lat, lon, alt, origin)
            info["frame"] = {"type": "enu", "ellipsoid": "WGS84", "origin": origin,
                             "axes": "X east, Y north, Z up (m)"}
        else:
            zone = utm_zone_number or utm_zone(float(np.mean(lon)))
            north = (float(np.mean(lat)) >= 0) if utm_north is None else bool(utm_north)
            E, N = utm_forward(lat, lon, zone, north)
            xyz = np.stack([E, N, alt], axis=-1)
            info["frame"] = {"type": "utm", "ellipsoid": "WGS84", "zone": int(zone), "north": north,
                             "axes": "X easting, Y northing, Z GPS altitude (m)"}
        pos = {e.file: xyz[i] for i, e in enumerate(gps)}
    else:
        pos = {}
        info["frame"] = {"type": "enu" if frame == "enu" else "utm", "ellipsoid": "WGS84",
                         "origin": tuple(origin) if origin is not None else None}
        info["warnings"].append("no photo has GPS: the object frame is undefined")
    for e in exifs:
        img = Image(id=e.file, camera=camera_key(e), file=e.file)
        if e.file in pos:
            img.X0 = np.array(pos[e.file], dtype=float)
            sig, src = _gps_sigma(e, sigma_default)
            if e.alt is None:
                sig = sig.copy()
                sig[2] = 100.0
                src += " (no altitude: mean altitude, σZ 100 m)"
                info["warnings"].append(f"{e.file}: GPS without altitude")
            img.sigma_X0 = sig
            info["sigma_source"][e.file] = src
        project.images[e.file] = img
        info["exif"][e.file] = e
    return project, info
