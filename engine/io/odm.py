"""OpenDroneMap / OpenSfM control files: ``gcp_list.txt``, ``geo.txt``, plain point lists.

``gcp_list.txt``
    First (non-blank, non-comment) line: the projection — ``WGS84 UTM 32N``, ``EPSG:32632``,
    ``+proj=utm +zone=32 +north ...``, or ``WGS84`` / ``EPSG:4326`` (then geo_x = longitude,
    geo_y = latitude, degrees).  Then one observation per line, whitespace separated::

        geo_x geo_y geo_z im_x im_y image_name [gcp_name] [extra ...]

    Lines whose first non-blank character is ``#`` are comments (whole lines only, as in
    OpenSfM).  Without a gcp_name, lines with identical coordinates are one point, named
    ``gcp_1``, ``gcp_2``, … in order of first appearance.

Pixel convention
    ODM hands ``gcp_list.txt`` to OpenSfM, whose ``normalized_image_coordinates`` computes
    ``(im_x + 0.5 − W/2) / max(W, H)``: integer ODM/OpenSfM pixel coordinates are pixel
    **centres** (OpenCV convention, the centre of the top-left pixel is (0, 0)).  The engine's
    centre of the top-left pixel is (0.5, 0.5), so on reading ``u = im_x + 0.5``,
    ``v = im_y + 0.5`` and :func:`write_gcp_list` subtracts 0.5 again.

``geo.txt``
    First line the projection, then ``image_name geo_x geo_y [geo_z] [omega phi kappa
    [horz_accuracy vert_accuracy]]`` (angles in degrees, accuracies in metres).

Every reader is strict: the first problem raises :class:`~engine.errors.InputError`
``file:line: field: problem`` (physical, 1-based line numbers).
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace

import numpy as np

from . import limits
from .atomic import write_files_atomically
from .exif import utm_forward, utm_inverse, utm_zone, geodetic_to_ecef, ecef_to_enu
from .project_csv import read_point_list, _load_text
from ..errors import InputError
from ..project import Image, ObjectPoint, Observation, Project

__all__ = ["GcpList", "GcpObservation", "GeoEntry", "GeoTxt", "parse_projection", "convert_to_frame",
           "read_gcp_list", "write_gcp_list", "read_geo_txt", "geo_txt_to_project", "read_point_csv",
           "gcps_to_project", "gcp_observations", "metric_gcps", "ODM_PIXEL_OFFSET", "GEO_TXT_DEFAULT_ACCURACY"]

#: Added to ODM/OpenSfM pixel coordinates to get the engine's (pixel centre (0,0) → (0.5,0.5)).
ODM_PIXEL_OFFSET = 0.5
#: σ (horizontal, vertical) in metres of a geo.txt position without accuracies (a GNSS fix)
GEO_TXT_DEFAULT_ACCURACY = (5.0, 10.0)

_NUMBER = limits.NUMBER_TEXT


@dataclass
class GcpObservation:
    """One line of a ``gcp_list.txt``: a GCP measured in an image (``uv`` in engine pixels)."""

    image: str
    gcp: str
    uv: np.ndarray
    line: int
    extra: tuple[str, ...] = ()


@dataclass
class GcpList:
    """Content of a ``gcp_list.txt``.

    Attributes
    ----------
    path : str
    projection : str
        The first line as written.
    crs : dict
        :func:`parse_projection` of it.
    gcps : dict
        GCP name → ``XYZ (3,)`` in the file's projection (lon, lat, h for WGS84).
    observations : list of GcpObservation
    gcp_lines : dict
        GCP name → first line it appears on.
    """

    path: str
    projection: str
    crs: dict
    gcps: dict[str, np.ndarray] = field(default_factory=dict)
    observations: list[GcpObservation] = field(default_factory=list)
    gcp_lines: dict[str, int] = field(default_factory=dict)


@dataclass
class GeoEntry:
    """One image of a ``geo.txt``: position, optional ω φ κ (degrees) and accuracies (m)."""

    image: str
    xyz: np.ndarray  # (3,), z NaN when not given
    opk_deg: np.ndarray | None
    accuracy: tuple[float, float] | None
    line: int


@dataclass
class GeoTxt:
    """Content of a ``geo.txt``: ``projection``, ``crs`` and ``images`` (name → GeoEntry)."""

    path: str
    projection: str
    crs: dict
    images: dict[str, GeoEntry] = field(default_factory=dict)


# ================================================================================ projection
def parse_projection(text: str, file: str = "<input>", line: int | None = 1) -> dict:
    """Interpret a projection line of an ODM file.

    Returns
    -------
    dict
        ``{"type": "utm", "zone": int, "north": bool}``, ``{"type": "wgs84"}`` (geo_x = lon,
        geo_y = lat in degrees) or ``{"type": "other", "text": ...}`` (kept, not convertible:
        coordinates are then used as they are).

    Raises
    ------
    InputError
        A UTM zone outside 1–60 or an empty line.
    """
    s = " ".join(text.split())
    if not s:
        raise InputError(file, line, "projection", "empty projection line")
    low = s.lower()

    def number(digits: str) -> int:
        if len(digits) > 6:  # int() of thousands of digits is refused by Python
            raise InputError(file, line, "projection", f"number '{digits[:12]}…' is too long")
        return int(digits)

    def utm(zone: int, north: bool) -> dict:
        if not 1 <= zone <= 60:
            raise InputError(file, line, "projection", f"UTM zone must be 1..60 (got {zone})")
        return {"type": "utm", "zone": zone, "north": north}

    m = re.fullmatch(r"wgs ?84 utm (\d+) ?([ns])", low)
    if m:
        return utm(number(m.group(1)), m.group(2) == "n")
    m = re.fullmatch(r"epsg:(\d+)", low)
    if m:
        code = number(m.group(1))
        if 32601 <= code <= 32660 or 32701 <= code <= 32760:
            return utm(code % 100, code < 32700)
        if code == 4326:
            return {"type": "wgs84"}
        return {"type": "other", "text": s}
    if low.startswith("+proj=utm") or " +proj=utm" in low:
        zm = re.search(r"\+zone=(\d+)", low)
        if not zm:
            raise InputError(file, line, "projection", "+proj=utm without +zone")
        if re.search(r"\+(ellps|datum)=(?!wgs84)", low):
            return {"type": "other", "text": s}
        return utm(number(zm.group(1)), "+south" not in low)
    if low in ("wgs84", "wgs 84", "+proj=longlat +datum=wgs84", "+proj=longlat +ellps=wgs84 +datum=wgs84 +no_defs"):
        return {"type": "wgs84"}
    return {"type": "other", "text": s}


# ============================================================================== low level
def _lines(path: str):
    """``(line_number, raw)`` of non-comment, non-blank lines of a text file."""
    text = _load_text(path, required=True)
    for number, raw in enumerate(text.split("\n"), start=1):
        s = raw.strip()
        if s and not s.startswith("#"):
            yield number, s


def _float(file: str, line: int, field: str, text: str) -> float:
    """Finite number of a field within the limits of :func:`engine.io.limits.parse_float`."""
    return limits.parse_float(file, line, field, text)


#: accepted UTM easting and northing [m] (projected coordinates a little beyond a zone's edge
#: included) and |height| [m] of the ODM files
UTM_EASTING = (0.0, 1_000_000.0)
UTM_NORTHING = (0.0, 10_000_000.0)
MAX_HEIGHT = 1e5


def _check_domain(file, line, crs, xyz, fields=("geo_x", "geo_y", "geo_z")) -> None:
    """Map coordinates within their projection's domain.

    WGS84: longitude in [−180, 180]°, latitude in [−90, 90]°; UTM: easting in
    :data:`UTM_EASTING`, northing in :data:`UTM_NORTHING`; any other projection: within
    ±``limits.MAX_COORDINATE``; heights within ±:data:`MAX_HEIGHT`.
    """
    if crs["type"] == "wgs84":
        if not -180.0 <= xyz[0] <= 180.0:
            raise InputError(file, line, fields[0], f"longitude {xyz[0]} outside -180..180")
        if not -90.0 <= xyz[1] <= 90.0:
            raise InputError(file, line, fields[1], f"latitude {xyz[1]} outside -90..90")
    elif crs["type"] == "utm":
        for name, v, (lo, hi), what in ((fields[0], xyz[0], UTM_EASTING, "easting"),
                                        (fields[1], xyz[1], UTM_NORTHING, "northing")):
            if not lo <= v <= hi:
                raise InputError(file, line, name, f"UTM {what} {v!r} m outside {lo:.0f}..{hi:.0f} m")
    else:
        for name, v in zip(fields[:2], xyz[:2]):
            limits.check_range(file, line, name, v, -limits.MAX_COORDINATE, limits.MAX_COORDINATE, "m")
    if len(xyz) > 2:
        limits.check_range(file, line, fields[2], xyz[2], -MAX_HEIGHT, MAX_HEIGHT, "m")


# ================================================================================ gcp_list
def _projection_header(path: str):
    """The data lines of an ODM file whose first line is the projection: ``(iterator over the
    remaining (line number, text), projection text, parsed CRS)``."""
    it = _lines(path)
    first = next(it, None)
    if first is None:
        raise InputError(path, None, "projection", "empty file: the first line must be the projection")
    pline, ptext = first
    return it, ptext, parse_projection(ptext, path, pline)


def read_gcp_list(path) -> GcpList:
    """Read an ODM / OpenSfM ``gcp_list.txt`` (``path``: str or os.PathLike) as a
    :class:`GcpList` whose observations are in engine pixel coordinates (ODM value + 0.5, see
    the module docstring).

    Raises
    ------
    InputError
        Missing file / projection line, or not a regular file within the size limit
        (:mod:`engine.io.limits`); a line with fewer than 6 fields; a non-numeric, non-finite
        or over-long value; coordinates outside the projection's domain (UTM easting
        0–1 000 000 m, northing 0–10 000 000 m, longitude ±180°, latitude ±90°, other
        projections ±1e8; heights ±1e5 m); image coordinates beyond ±1e6 px; a named GCP
        repeated with different coordinates; the same GCP twice in one image.
    """
    path = os.fspath(path)
    it, ptext, crs = _projection_header(path)
    out = GcpList(path=path, projection=ptext, crs=crs)
    names_fields = ("geo_x", "geo_y", "geo_z", "im_x", "im_y")
    unnamed: dict[tuple[float, float, float], str] = {}
    rows = []
    for number, raw in it:
        words = raw.split()
        if len(words) < 6:
            raise InputError(path, number, "row",
                             f"expected 'geo_x geo_y geo_z im_x im_y image_name [gcp_name]', "
                             f"found {len(words)} field{'s' if len(words) != 1 else ''}")
        vals = [_float(path, number, f, w) for f, w in zip(names_fields, words[:5])]
        _check_domain(path, number, crs, vals[:3])
        for f, v in zip(names_fields[3:], vals[3:]):
            limits.check_range(path, number, f, v, -limits.MAX_IMAGE_SIDE, limits.MAX_IMAGE_SIDE, "px")
        image = words[5]
        name = words[6] if len(words) > 6 else None
        rows.append((number, tuple(vals[:3]), np.array(vals[3:5]) + ODM_PIXEL_OFFSET, image, name,
                     tuple(words[7:])))
    named = {r[4] for r in rows if r[4] is not None}
    counter = 0
    seen_obs: dict[tuple[str, str], int] = {}
    for number, xyz, uv, image, name, extra in rows:
        if name is None:
            if xyz not in unnamed:
                counter += 1
                while f"gcp_{counter}" in named:
                    counter += 1
                unnamed[xyz] = f"gcp_{counter}"
            name = unnamed[xyz]
        if name in out.gcps:
            if tuple(out.gcps[name]) != xyz:
                raise InputError(path, number, "gcp_name",
                                 f"GCP {name!r} has other coordinates on line {out.gcp_lines[name]}")
        else:
            out.gcps[name] = np.array(xyz, dtype=float)
            out.gcp_lines[name] = number
        key = (image, name)
        if key in seen_obs:
            raise InputError(path, number, "image_name",
                             f"GCP {name!r} measured twice in image {image!r} (first on line {seen_obs[key]})")
        seen_obs[key] = number
        out.observations.append(GcpObservation(image=image, gcp=name, uv=uv, line=number, extra=extra))
    return out


def _fmt(v: float) -> str:
    return repr(float(v))


def write_gcp_list(path, projection: str, gcps, observations) -> str:
    """Write a ``gcp_list.txt`` (atomically).

    Parameters
    ----------
    path : str or os.PathLike
    projection : str
        First line, e.g. ``"EPSG:32617"`` or ``"WGS84 UTM 17N"``.
    gcps : dict
        name → XYZ (3,) in that projection.
    observations : iterable
        :class:`GcpObservation` or ``(image, gcp, uv)`` tuples with ``uv`` in **engine** pixel
        coordinates (0.5 is subtracted for the ODM convention).

    Returns
    -------
    str
        The path written.
    """
    projection = " ".join(str(projection).split())
    if not projection:
        raise ValueError("projection must not be empty")
    lines = [projection]
    for o in observations:
        if isinstance(o, GcpObservation):
            image, gcp, uv = o.image, o.gcp, o.uv
        else:
            image, gcp, uv = o
        for label, s in (("image", image), ("gcp", gcp)):
            if not s or any(c.isspace() for c in str(s)):
                raise ValueError(f"{label} name {s!r} is empty or contains blanks")
        if gcp not in gcps:
            raise ValueError(f"observation of unknown GCP {gcp!r}")
        X = [float(a) for a in gcps[gcp]]
        x, y = float(uv[0]) - ODM_PIXEL_OFFSET, float(uv[1]) - ODM_PIXEL_OFFSET
        lines.append(" ".join([_fmt(X[0]), _fmt(X[1]), _fmt(X[2]), _fmt(x), _fmt(y), str(image), str(gcp)]))
    path = os.fspath(path)
    write_files_atomically({path: "\n".join(lines) + "\n"})
    return path


# ================================================================================== geo.txt
def metric_gcps(gl: GcpList) -> tuple[dict[str, np.ndarray], str]:
    """GCPs of a :class:`GcpList` in a metric frame: projected coordinates as given; WGS84
    lon/lat → UTM in the zone (and hemisphere) of their mean longitude (latitude).

    Returns
    -------
    gcps : dict
        name → ``(3,)`` float64 ``(E, N, h)`` / projected ``(x, y, z)``.
    crs : str
        ``"WGS84 UTM <zone><N|S>"`` after the conversion, else the file's projection line.
    """
    if gl.crs.get("type") == "wgs84" and gl.gcps:
        lon0 = float(np.mean([v[0] for v in gl.gcps.values()]))
        lat0 = float(np.mean([v[1] for v in gl.gcps.values()]))
        zone, north = utm_zone(lon0), lat0 >= 0
        out = {}
        for k, v in gl.gcps.items():
            e, n = utm_forward(v[1], v[0], zone, north)
            out[k] = np.array([float(e), float(n), float(v[2])])
        return out, f"WGS84 UTM {zone}{'N' if north else 'S'}"
    return {k: np.asarray(v, float) for k, v in gl.gcps.items()}, gl.projection


def read_geo_txt(path) -> GeoTxt:
    """Read an ODM ``geo.txt`` (image positions, optional attitude and accuracies).

    Lines: ``image_name geo_x geo_y [geo_z] [omega phi kappa [horz_accuracy vert_accuracy]]``,
    i.e. 3, 4, 7 or 9 fields.  Angles are degrees (kept in degrees in ``GeoEntry.opk_deg``).

    Raises
    ------
    InputError
        Wrong field count, bad number, coordinates outside the projection's domain (as for
        :func:`read_gcp_list`), angles beyond ±1e4°, a negative accuracy or one outside the σ
        range of metres, a duplicate image, or no image line at all (field ``image_name``).
    """
    path = os.fspath(path)
    it, ptext, crs = _projection_header(path)
    out = GeoTxt(path=path, projection=ptext, crs=crs)
    names = ("geo_x", "geo_y", "geo_z", "omega", "phi", "kappa", "horz_accuracy", "vert_accuracy")
    for number, raw in it:
        words = raw.split()
        if len(words) not in (3, 4, 7, 9):
            raise InputError(path, number, "row",
                             "expected 'image_name geo_x geo_y [geo_z] [omega phi kappa "
                             f"[horz_accuracy vert_accuracy]]' (3, 4, 7 or 9 fields), found {len(words)}")
        image = words[0]
        vals = [_float(path, number, f, w) for f, w in zip(names, words[1:])]
        _check_domain(path, number, out.crs, vals[:3])
        for f, v in zip(names[3:6], vals[3:6]):
            limits.check_range(path, number, f, v, -limits.MAX_ANGLE_DEG, limits.MAX_ANGLE_DEG, "degrees")
        if image in out.images:
            raise InputError(path, number, "image_name",
                             f"duplicate image {image!r} (first on line {out.images[image].line})")
        xyz = np.array(vals[:3] if len(vals) >= 3 else vals[:2] + [math.nan], dtype=float)
        opk = np.array(vals[3:6]) if len(vals) >= 6 else None
        acc = None
        if len(vals) == 8:
            for f, v in zip(names[6:], vals[6:]):
                if v < 0:
                    raise InputError(path, number, f, f"an accuracy must not be negative (got {v})")
                limits.check_sigma(path, number, f, v, "m", zero_ok=True)
            acc = (vals[6], vals[7])
        out.images[image] = GeoEntry(image=image, xyz=xyz, opk_deg=opk, accuracy=acc, line=number)
    if not out.images:
        raise InputError(path, None, "image_name", "no image positions (only the projection line)")
    return out


def geo_txt_to_project(geo) -> Project:
    """The camera positions of a ``geo.txt`` as a project of GNSS observations, metric frame.

    Parameters
    ----------
    geo : GeoTxt or path
        :func:`read_geo_txt` output, or the file.

    Returns
    -------
    Project
        One image per entry (id = file = the image name, no camera) with ``X0`` = the position
        and ``sigma_X0`` = ``(h, h, v)`` from the entry's accuracies, else
        :data:`GEO_TXT_DEFAULT_ACCURACY`.  WGS84 longitude/latitude become UTM easting/northing
        in the zone of the mean longitude (hemisphere per entry); projected coordinates stay as
        given; a missing height becomes 0.
    """
    if not isinstance(geo, GeoTxt):
        geo = read_geo_txt(geo)
    out = Project()
    wgs84 = geo.crs.get("type") == "wgs84"
    if wgs84:
        zone = utm_zone(float(np.mean([e.xyz[0] for e in geo.images.values()])))
    for name, e in geo.images.items():
        x = np.asarray(e.xyz, float).copy()
        if wgs84:
            E, N = utm_forward(x[1], x[0], zone, x[1] >= 0)
            x[:2] = [float(E), float(N)]
        if not np.isfinite(x[2]):
            x[2] = 0.0
        h, v = e.accuracy if e.accuracy is not None else GEO_TXT_DEFAULT_ACCURACY
        out.images[name] = Image(name, "", name, X0=x, sigma_X0=np.array([h, h, v], float))
    return out


# ============================================================================ point lists
def read_point_csv(path):
    """Read a total-station point list: ``id,X,Y,Z[,sigma]`` or ``id X Y Z [sigma]``.

    The separator is a comma when the first data line contains one, else whitespace.  A header
    row is optional (the first non-comment row is a header when its second cell is not a
    number); ``#`` comment lines and blank lines are skipped.  Comma files are read by
    :func:`engine.io.read_point_list`, with the same rules.

    Returns
    -------
    ids : list of str
    XYZ : ndarray, shape (N, 3)
    sigma : ndarray, shape (N,), or None
        None when there is no σ column; otherwise every row needs a σ > 0.

    Raises
    ------
    InputError
    """
    path = os.fspath(path)
    rows = list(_lines(path))
    if rows and "," in rows[0][1]:
        return read_point_list(path, 3)
    ids, xyz, sig = [], [], []
    first_line: dict[str, int] = {}
    ncells = None
    for k, (number, raw) in enumerate(rows):
        words = raw.split()
        if k == 0 and len(words) >= 2 and not _NUMBER.match(words[1]):
            continue  # header
        if ncells is None:
            if len(words) not in (4, 5):
                raise InputError(path, number, "row", f"expected 4 or 5 fields, found {len(words)}")
            ncells = len(words)
        elif len(words) != ncells:
            raise InputError(path, number, "row", f"expected {ncells} fields, found {len(words)}")
        pid = words[0]
        if pid in first_line:
            raise InputError(path, number, "id", f"duplicate point id {pid!r} (first on line {first_line[pid]})")
        first_line[pid] = number
        ids.append(pid)
        xyz.append([limits.check_range(path, number, f, _float(path, number, f, w), -limits.MAX_COORDINATE,
                                       limits.MAX_COORDINATE, "m") for f, w in zip("XYZ", words[1:4])])
        if ncells == 5:
            s = _float(path, number, "sigma", words[4])
            if not s > 0:
                raise InputError(path, number, "sigma", f"must be positive (got {words[4]})")
            limits.check_sigma(path, number, "sigma", s, "m")
            sig.append(s)
    return ids, np.array(xyz, dtype=float).reshape(-1, 3), (np.array(sig) if ncells == 5 else None)


# ============================================================================ into a project
def convert_to_frame(xyz: np.ndarray, crs: dict, frame: dict | None, file: str, line: int | None) -> np.ndarray:
    """GCP coordinates ``(N, 3)`` in ``crs`` (``GcpList.crs``) → the project's object frame
    ``frame`` (``info["frame"]`` of :func:`engine.io.exif.images_from_exif`); errors name
    ``file:line``."""
    if frame is None or frame.get("type") is None:
        return xyz
    ftype = frame["type"]
    if crs["type"] == "other":
        raise InputError(file, line, "projection",
                         f"cannot convert {crs['text']!r} to the project's {ftype} frame")
    if crs["type"] == "utm":
        if ftype == "utm" and frame.get("zone") == crs["zone"] and bool(frame.get("north")) == crs["north"]:
            return xyz
        lat, lon = utm_inverse(xyz[:, 0], xyz[:, 1], crs["zone"], crs["north"])
    else:  # wgs84: lon, lat, h
        lon, lat = xyz[:, 0], xyz[:, 1]
    h = xyz[:, 2]
    if ftype == "enu":
        origin = frame.get("origin")
        if origin is None:
            raise InputError(file, line, "projection", "the project's ENU frame has no origin")
        return ecef_to_enu(geodetic_to_ecef(lat, lon, h), origin)
    if ftype == "utm":
        E, N = utm_forward(lat, lon, frame["zone"], frame["north"])
        return np.stack([E, N, h], axis=-1)
    raise ValueError(f"unknown frame type {ftype!r}")


def gcps_to_project(project: Project, gcp_list: GcpList, roles=None, frame=None, sigma=None,
                    check_bounds: bool = True) -> Project:
    """Merge the GCPs and their image observations of a ``gcp_list.txt`` into a project.

    Parameters
    ----------
    project : Project
        Not modified; a new project (sharing cameras and images) is returned.
    gcp_list : GcpList
        From :func:`read_gcp_list`.
    roles : dict, optional
        GCP name → ``"control"`` or ``"check"``; missing names are control.
    frame : dict, optional
        The project's object frame, e.g. ``info["frame"]`` of
        :func:`~engine.io.exif.images_from_exif` (``{"type": "enu", "origin": ...}`` or
        ``{"type": "utm", "zone", "north"}``).  GCPs in UTM or WGS84 are converted to it;
        None keeps the file's coordinates unchanged.
    sigma : (σX, σY, σZ), optional
        σ of the GCP coordinates in metres; None = fixed control.
    check_bounds : bool
        Reject observations outside ``[0, W] × [0, H]`` of the image's camera.

    Returns
    -------
    Project

    Raises
    ------
    InputError
        (reported at the gcp file's line) an image that is not in the project (matched by image
        id or by ``Image.file``), an observation outside the image, a GCP id that is already a
        project point, an unknown role, or coordinates that cannot be converted.
    """
    file = gcp_list.path
    roles = dict(roles or {})
    for name, role in roles.items():
        if role not in ("control", "check"):
            raise InputError(file, None, "role", f"role of {name!r} must be control or check (got {role!r})")
        if name not in gcp_list.gcps:
            raise InputError(file, None, "gcp_name", f"role given for unknown GCP {name!r}")
    new = replace(project, cameras=dict(project.cameras), images=dict(project.images),
                  points=dict(project.points), observations=list(project.observations),
                  distances=list(project.distances))
    names = list(gcp_list.gcps)
    if names:
        xyz = np.array([gcp_list.gcps[n] for n in names], dtype=float).reshape(-1, 3)
        conv = convert_to_frame(xyz, gcp_list.crs, frame, file, gcp_list.gcp_lines[names[0]])
        for n, X in zip(names, conv):
            if n in new.points:
                raise InputError(file, gcp_list.gcp_lines[n], "gcp_name", f"point {n!r} already in the project")
            new.points[n] = ObjectPoint(id=n, XYZ=np.array(X, dtype=float),
                                        sigma=None if sigma is None else np.array(sigma, dtype=float),
                                        role=roles.get(n, "control"))
    new.observations.extend(gcp_observations(new, gcp_list, check_bounds=check_bounds))
    return new


def gcp_observations(project: Project, gcp_list: GcpList, check_bounds: bool = True) -> list[Observation]:
    """The image measurements of a gcp list as ``Observation``s of ``project``'s images.

    An ``image_name`` is matched to an image by id, by ``Image.file`` or by the base name of
    ``Image.file``.  Raises ``InputError`` at the gcp file's line for an unknown image and (with
    ``check_bounds``) for a measurement outside ``[0, W] × [0, H]`` of the image's camera.
    """
    file = gcp_list.path
    by_file = {}
    for img in project.images.values():
        if img.file:
            by_file.setdefault(os.path.basename(img.file), img.id)
            by_file[img.file] = img.id
    out = []
    for o in gcp_list.observations:
        img_id = o.image if o.image in project.images else by_file.get(o.image,
                                                                       by_file.get(os.path.basename(o.image)))
        if img_id is None:
            raise InputError(file, o.line, "image_name", f"unknown image {o.image!r}")
        if check_bounds:
            cam = project.cameras[project.images[img_id].camera]
            u, v = o.uv
            if not (0.0 <= u <= cam.width and 0.0 <= v <= cam.height):
                raise InputError(file, o.line, "im_x" if not 0.0 <= u <= cam.width else "im_y",
                                 f"pixel ({u - ODM_PIXEL_OFFSET:g}, {v - ODM_PIXEL_OFFSET:g}) outside the "
                                 f"{cam.width}x{cam.height} image {o.image!r}")
        out.append(Observation(image=img_id, point=o.gcp, uv=np.array(o.uv, dtype=float), line=o.line))
    return out
