"""Read and write the project folder (the engine's native input) and plain point lists.

The format is specified in docs/project_format.md.  In short, a project folder holds

* ``cameras.csv``      (required) interior orientation, pixels;
* ``images.csv``       (required) photos and their optional exterior orientation, metres/degrees;
* ``points.csv``       (optional) object points with role control / check / tie;
* ``observations.csv`` (optional) measured image points, pixels;
* ``distances.csv``    (optional) scale bars.

Every file is comma-separated with a header row; whole-line ``#`` comments and blank lines are
skipped but still counted, so every :class:`~engine.errors.InputError` names the physical line
(``file:line: field: problem``).  Reading is all-or-nothing: the first problem raises and no
partial project is ever returned.  Angles are degrees in the files and radians in memory.
"""
from __future__ import annotations

import csv
import decimal
import math
import os
from dataclasses import dataclass
from decimal import Decimal
from fractions import Fraction

import numpy as np

from . import limits
from .limits import MAX_ANGLE_DEG, MAX_COORDINATE

from ..geometry.camera import Camera, DISTORTION_PARAMS
from ..errors import InputError
from ..project import Distance, Image, ObjectPoint, Observation, Project, ROLES

__all__ = ["read_project", "write_project", "read_point_list", "read_observations", "photo_file_text",
           "PROJECT_FILES"]

CAMERAS, IMAGES, POINTS, OBSERVATIONS, DISTANCES = (
    "cameras.csv", "images.csv", "points.csv", "observations.csv", "distances.csv")
#: File names of a project folder, in reading order.
PROJECT_FILES = (CAMERAS, IMAGES, POINTS, OBSERVATIONS, DISTANCES)

_NUMBER, _NONFINITE = limits.NUMBER_TEXT, limits.NONFINITE_TEXT
#: accepted range of ``pixel_size_mm`` [mm]
_PIXEL_SIZE_MM = (1e-6, 10.0)


# =============================================================================== table layout
@dataclass(frozen=True)
class _Layout:
    """Columns of one CSV file: required ones, optional ones, groups that go together."""

    required: tuple[str, ...]
    optional: tuple[str, ...] = ()
    groups: tuple[tuple[str, ...], ...] = ()

    @property
    def known(self) -> tuple[str, ...]:
        return self.required + self.optional


_LAYOUTS = {
    CAMERAS: _Layout(("camera", "width", "height", "f", "cx", "cy"),
                     DISTORTION_PARAMS + ("pixel_size_mm",)),
    IMAGES: _Layout(("image", "camera"),
                    ("file", "X0", "Y0", "Z0", "omega", "phi", "kappa",
                     "sX0", "sY0", "sZ0", "somega", "sphi", "skappa", "Xg", "Yg", "Zg"),
                    (("X0", "Y0", "Z0"), ("omega", "phi", "kappa"),
                     ("sX0", "sY0", "sZ0"), ("somega", "sphi", "skappa"), ("Xg", "Yg", "Zg"))),
    POINTS: _Layout(("point", "X", "Y", "Z"), ("sX", "sY", "sZ", "role"), (("sX", "sY", "sZ"),)),
    OBSERVATIONS: _Layout(("image", "point", "x", "y"), ("sx", "sy"), (("sx", "sy"),)),
    DISTANCES: _Layout(("point1", "point2", "distance"), ("sigma",)),
}


# =============================================================================== low level
def _load_text(path: str, required: bool) -> str | None:
    """Text of ``path`` (None when it is absent and not required).

    Only a regular file of at most ``limits.MAX_BYTES["csv"]`` bytes is read
    (:func:`engine.io.limits.check_regular_file`).
    """
    if not os.path.exists(path):
        if required:
            raise InputError(path, None, "file", "required file is missing")
        return None
    data = limits.read_bounded(path, limits.MAX_BYTES["csv"], "required file is missing")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise InputError(path, line, "file", "is not UTF-8 text") from None
    # universal newlines: \r\n and a lone \r both end a physical line
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _is_skipped(raw: str) -> bool:
    s = raw.strip()
    return not s or s.startswith("#")


def _split(file: str, line: int, raw: str) -> list[str]:
    """One physical line → stripped cells (csv quoting rules, one line per record)."""
    try:
        rows = list(csv.reader([raw], strict=True, skipinitialspace=True))
    except csv.Error as exc:
        raise InputError(file, line, "row", f"malformed CSV ({exc})") from None
    return [c.strip() for c in rows[0]] if rows else []


def _records(file: str, text: str):
    """Yield ``(line_number, cells)`` for every non-comment, non-blank physical line."""
    for number, raw in enumerate(text.split("\n"), start=1):
        if _is_skipped(raw):
            continue
        cells = _split(file, number, raw)
        if not any(cells):  # a row of empty cells (",,,," exported by spreadsheets)
            continue
        yield number, cells


def _parse_number(file: str, line: int, field: str, text: str) -> float:
    """Finite float of a number cell (:func:`engine.io.limits.parse_float`: at most
    ``MAX_NUMBER_CHARS`` characters, an exponent of at most 3 digits)."""
    return limits.parse_float(file, line, field, text)


#: σ checks of :meth:`_Row.number`: unit of :data:`engine.io.limits.SIGMA_RANGE`, 0 allowed
_SIGMA_CHECKS = {"sigma": ("m", True), "sigma_px": ("px", False), "sigma_deg": ("deg", True)}


class _Row:
    """One data row: cell access with the file/line/field context for error messages."""

    def __init__(self, file: str, line: int, cells: dict[str, str]):
        self.file, self.line, self.cells = file, line, cells

    def error(self, field: str, problem: str) -> InputError:
        return InputError(self.file, self.line, field, problem)

    def text(self, col: str) -> str:
        return self.cells.get(col, "")

    def ident(self, col: str) -> str:
        value = self.text(col)
        if not value:
            raise self.error(col, "empty id")
        return value

    def number(self, col: str, required: bool = False, check: str | None = None,
               bound: float | None = None) -> float | None:
        """Float value of a cell; None when blank (error if ``required``).

        ``check``: ``"positive"`` (> 0), or a σ: ``"sigma"`` (metres, 0 allowed = fixed),
        ``"sigma_px"`` (pixels, > 0), ``"sigma_deg"`` (degrees, 0 allowed) — σ within the floors
        and ceilings of :data:`engine.io.limits.SIGMA_RANGE`.  ``bound``: ``|value| ≤ bound``.
        """
        text = self.text(col)
        if not text:
            if required:
                raise self.error(col, "missing value")
            return None
        value = _parse_number(self.file, self.line, col, text)
        if check == "positive" and not value > 0:
            raise self.error(col, f"must be positive (got {text})")
        if check in _SIGMA_CHECKS:
            if value < 0:
                raise self.error(col, f"a standard deviation must not be negative (got {text})")
            unit, zero_ok = _SIGMA_CHECKS[check]
            limits.check_sigma(self.file, self.line, col, value, unit, zero_ok)
        if bound is not None and not abs(value) <= bound:
            raise self.error(col, f"{text} is outside the accepted range ±{bound:g}")
        return value

    def integer(self, col: str) -> int:
        value = self.number(col, required=True)
        if not float(value).is_integer():
            raise self.error(col, f"'{self.text(col)}' is not an integer")
        if value <= 0:
            raise self.error(col, f"must be positive (got {self.text(col)})")
        return int(value)

    def group(self, cols: tuple[str, ...], check: str | None = None,
              bound: float | None = None) -> list[float] | None:
        """All-or-none group of numbers (e.g. X0, Y0, Z0): list of floats or None."""
        values = [self.number(c, check=check, bound=bound) for c in cols]
        given = [v is not None for v in values]
        if not any(given):
            return None
        if not all(given):
            missing = cols[given.index(False)]
            raise self.error(missing, f"give all of {', '.join(cols)} or none")
        return values


def _table(file: str, text: str, layout: _Layout):
    """Parse a whole file against ``layout``; return the list of :class:`_Row`."""
    records = _records(file, text)
    first = next(records, None)
    if first is None:
        raise InputError(file, None, "header", "no header row (the file is empty)")
    hline, header = first
    seen: dict[str, int] = {}
    for i, name in enumerate(header):
        if not name:
            raise InputError(file, hline, f"column {i + 1}", "empty column name")
        if name in seen:
            raise InputError(file, hline, name, f"duplicate column (first is column {seen[name] + 1})")
        seen[name] = i
        if name not in layout.known:
            raise InputError(file, hline, name, "unknown column")
    for name in layout.required:
        if name not in seen:
            raise InputError(file, hline, name, "missing column")
    for group in layout.groups:
        present = [c in seen for c in group]
        if any(present) and not all(present):
            missing = group[present.index(False)]
            raise InputError(file, hline, missing, f"missing column ({', '.join(group)} go together)")
    rows = []
    for line, cells in records:
        if len(cells) != len(header):
            raise InputError(file, line, "row", f"expected {len(header)} cells, found {len(cells)}")
        rows.append(_Row(file, line, dict(zip(header, cells))))
    return rows


def _check_unique(row: _Row, col: str, what: str, value: str, first_lines: dict[str, int]) -> None:
    if value in first_lines:
        raise row.error(col, f"duplicate {what} id '{value}' (first on line {first_lines[value]})")
    first_lines[value] = row.line


# π/180 to 64 digits: degrees → radians is computed exactly and rounded once, so that
# _fmt_deg can always find a decimal text that reads back to the very same float.
_PI_OVER_180 = Fraction("3.141592653589793238462643383279502884197169399375105820974944592") / 180


def _deg_to_rad(text: str) -> float:
    """Correctly rounded radians of a validated decimal number text in degrees."""
    return float(Fraction(text) * _PI_OVER_180)


def _angles(row: _Row, cols: tuple[str, ...], check: str | None = None) -> np.ndarray | None:
    """All-or-none triple of angles in degrees (``|angle| ≤ MAX_ANGLE_DEG``) → radians ``(3,)``
    or None."""
    if row.group(cols, check=check, bound=MAX_ANGLE_DEG) is None:
        return None
    return np.array([_deg_to_rad(row.text(c)) for c in cols], dtype=float)


# =============================================================================== project reader
def _parse_project(folder: str, texts: dict[str, str | None], paths: dict | None = None) -> Project:
    """Build a :class:`Project` from file texts (None = file absent); raises InputError.

    ``paths`` overrides the file name reported in errors for some of the files.
    """
    path = {name: os.path.join(folder, name) for name in PROJECT_FILES}
    path.update(paths or {})
    project = Project(path=folder)

    # -------------------------------------------------------------- cameras.csv
    lines: dict[str, int] = {}
    for row in _table(path[CAMERAS], texts[CAMERAS], _LAYOUTS[CAMERAS]):
        cid = row.ident("camera")
        _check_unique(row, "camera", "camera", cid, lines)
        width, height = row.integer("width"), row.integer("height")
        f = row.number("f", required=True, check="positive")
        cx, cy = row.number("cx", required=True), row.number("cy", required=True)
        dist = {n: row.number(n) or 0.0 for n in DISTORTION_PARAMS}
        limits.check_camera(row.file, row.line, width, height, f, cx, cy, dist)
        pixel = row.number("pixel_size_mm", check="positive")
        if pixel is not None:
            limits.check_range(row.file, row.line, "pixel_size_mm", pixel, *_PIXEL_SIZE_MM, "mm")
        project.cameras[cid] = Camera(cid, width, height, f, cx, cy, **dist, pixel_size_mm=pixel)

    # -------------------------------------------------------------- images.csv
    lines = {}
    for row in _table(path[IMAGES], texts[IMAGES], _LAYOUTS[IMAGES]):
        iid = row.ident("image")
        _check_unique(row, "image", "image", iid, lines)
        cam = row.ident("camera")
        if cam not in project.cameras:
            raise row.error("camera", f"unknown camera '{cam}'")
        X0 = row.group(("X0", "Y0", "Z0"), bound=MAX_COORDINATE)
        opk = _angles(row, ("omega", "phi", "kappa"))
        sX0 = row.group(("sX0", "sY0", "sZ0"), check="sigma")
        sopk = _angles(row, ("somega", "sphi", "skappa"), check="sigma_deg")
        Xg = row.group(("Xg", "Yg", "Zg"), bound=MAX_COORDINATE)
        if sX0 is not None and X0 is None and Xg is None:
            raise row.error("sX0", "sigma of the position given but X0, Y0, Z0 (and Xg, Yg, Zg) are blank")
        if Xg is not None and sX0 is None:
            raise row.error("Xg", "a GNSS position needs its sigma sX0, sY0, sZ0")
        if sopk is not None and opk is None:
            raise row.error("somega", "sigma of the attitude given but omega, phi, kappa are blank")
        project.images[iid] = Image(
            iid, cam, row.text("file"),
            X0=None if X0 is None else np.array(X0, dtype=float), opk=opk,
            sigma_X0=None if sX0 is None else np.array(sX0, dtype=float), sigma_opk=sopk,
            X0_gnss=None if Xg is None else np.array(Xg, dtype=float), line=row.line)

    # -------------------------------------------------------------- points.csv
    lines = {}
    rows = _table(path[POINTS], texts[POINTS], _LAYOUTS[POINTS]) if texts[POINTS] is not None else []
    for row in rows:
        pid = row.ident("point")
        _check_unique(row, "point", "point", pid, lines)
        project.points[pid] = _parse_point(row, pid)

    # -------------------------------------------------------------- observations.csv
    pairs: dict[tuple[str, str], int] = {}
    rows = (_table(path[OBSERVATIONS], texts[OBSERVATIONS], _LAYOUTS[OBSERVATIONS])
            if texts[OBSERVATIONS] is not None else [])
    for row in rows:
        iid = row.ident("image")
        if iid not in project.images:
            raise row.error("image", f"unknown image '{iid}'")
        pid = row.ident("point")
        if (iid, pid) in pairs:
            raise row.error("point", f"duplicate observation of point '{pid}' in image '{iid}' "
                                     f"(first on line {pairs[iid, pid]})")
        pairs[iid, pid] = row.line
        uv = np.array([row.number("x", required=True), row.number("y", required=True)], dtype=float)
        cam = project.cameras[project.images[iid].camera]
        limits.check_uv(row.file, row.line, ("x", "y"), uv, cam.width, cam.height)
        sig = row.group(("sx", "sy"))
        if sig is not None:  # an observation's σ is in pixels; 0 (an infinite weight) is refused
            for col, s in zip(("sx", "sy"), sig):
                if s == 0:
                    raise row.error(col, "must be positive (got 0): an observation needs a finite weight")
                limits.check_sigma(row.file, row.line, col, s, "px")
        if pid not in project.points:  # tie points need not be listed in points.csv
            project.points[pid] = ObjectPoint(pid)
        project.observations.append(Observation(
            iid, pid, uv, None if sig is None else np.array(sig, dtype=float), line=row.line))

    # -------------------------------------------------------------- distances.csv
    if texts[DISTANCES] is not None:
        for row in _table(path[DISTANCES], texts[DISTANCES], _LAYOUTS[DISTANCES]):
            ends = []
            for col in ("point1", "point2"):
                pid = row.ident(col)
                if pid not in project.points:
                    raise row.error(col, f"unknown point '{pid}'")
                ends.append(pid)
            if ends[0] == ends[1]:
                raise row.error("point2", f"same point as point1 ('{ends[0]}')")
            d = row.number("distance", required=True, check="positive", bound=MAX_COORDINATE)
            project.distances.append(Distance(ends[0], ends[1], d, row.number("sigma", check="sigma")))
    return project


def _parse_point(row: _Row, pid: str) -> ObjectPoint:
    raw_role = row.text("role")
    role = raw_role.lower() or "tie"
    if role not in ROLES:
        raise row.error("role", f"unknown role '{raw_role}' (expected control, check or tie)")
    axes, scols = ("X", "Y", "Z"), ("sX", "sY", "sZ")
    xyz = [row.number(c, bound=MAX_COORDINATE) for c in axes]
    sig = [row.number(c, check="sigma") for c in scols]
    given = [v is not None for v in xyz]
    for a, s, v in zip(axes, scols, xyz):
        if v is None and row.text(s):
            raise row.error(s, f"sigma given but {a} is blank")
    if role == "control":
        if not any(given):
            raise row.error("X", "a control point needs at least one of X, Y, Z")
        XYZ = np.array([v if v is not None else np.nan for v in xyz], dtype=float)
        sigma = np.array([(s or 0.0) if g else np.inf for s, g in zip(sig, given)], dtype=float)
        return ObjectPoint(pid, XYZ, sigma, role)
    if not all(given):
        if role == "check":
            raise row.error(axes[given.index(False)], "a check point needs X, Y and Z")
        if any(given):
            raise row.error(axes[given.index(False)], "give all of X, Y, Z or none (tie point)")
    sig_given = [s is not None for s in sig]
    if any(sig_given) and not all(sig_given):
        raise row.error(scols[sig_given.index(False)], "give all of sX, sY, sZ or none")
    return ObjectPoint(pid,
                       np.array(xyz, dtype=float) if all(given) else None,
                       np.array(sig, dtype=float) if all(sig_given) else None,
                       role)


def read_project(folder) -> Project:
    """Read a project folder.

    Parameters
    ----------
    folder : str or os.PathLike
        Folder holding ``cameras.csv`` and ``images.csv`` (required) and optionally
        ``points.csv``, ``observations.csv`` and ``distances.csv``.

    Returns
    -------
    Project
        Cameras, images (``X0 (3,)`` m, ``opk (3,)`` rad, σ ``(3,)`` or None), points
        (``XYZ (3,)`` or None, ``sigma (3,)`` or None), observations (``uv (2,)`` px,
        ``sigma (2,)`` or None, ``line``) and distances.  Points that occur only in
        ``observations.csv`` become tie points with ``XYZ = None``.  ``Project.path`` is
        ``str(folder)``; ``Image.file`` is kept as written (a path relative to ``folder``, an
        absolute path, or a bare name of an older project whose photos are in
        ``folder/images/``; :func:`engine.workflows.photos.photo_path` resolves it) and
        ``Image.line`` is its line in ``images.csv``.

    Raises
    ------
    InputError
        On the first problem found, as ``<folder>/<file>:line: field: problem``.  Nothing is
        returned in that case (reading is all-or-nothing).
    """
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise InputError(folder, None, "folder", "is not a directory" if os.path.exists(folder)
                         else "project folder does not exist")
    _complete_transaction(folder)
    texts = {name: _load_text(os.path.join(folder, name), required=name in (CAMERAS, IMAGES))
             for name in PROJECT_FILES}
    return _parse_project(folder, texts)


def _complete_transaction(folder: str) -> None:
    """Hook of :func:`read_project` (the write side's): complete a :func:`write_project` that was
    interrupted (:func:`engine.io.atomic.recover_folder`), so the folder holds exactly the old
    or exactly the new project; an unreadable journal is an InputError naming it."""
    from .atomic import JOURNAL, TX_PREFIX, recover_folder
    try:
        names = os.listdir(folder)
    except OSError:
        return
    if not any(n == JOURNAL or n.startswith(TX_PREFIX) for n in names):
        return
    try:
        recover_folder(folder)
    except ValueError as e:
        raise InputError(os.path.join(folder, JOURNAL), None, "journal", str(e)) from None
    except OSError as e:
        raise InputError(os.path.join(folder, JOURNAL), None, "journal",
                         f"an interrupted write could not be completed ({e})") from None


# =============================================================================== writer
def _fmt(value) -> str:
    """Shortest text that parses back to exactly the same float64."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"cannot write non-finite number {v!r}")
    return repr(v)


def _fmt_deg(rad) -> str:
    """Degrees text of an angle in radians that reads back to exactly the same float.

    The shortest ``repr`` of a float within a few ulps of ``math.degrees(rad)`` that reads back
    exactly is used (so an angle read from ``1.5`` is written as ``1.5`` again); otherwise the
    exact degree value is written with just enough significant digits (17 to 30) to round back
    to the same radians.
    """
    r = float(rad)
    if not math.isfinite(r):
        raise ValueError(f"cannot write non-finite angle {r!r}")
    near = [math.degrees(r)]
    for _ in range(3):
        near = [math.nextafter(near[0], -math.inf), *near, math.nextafter(near[-1], math.inf)]
    short = [t for t in map(_fmt, near) if _deg_to_rad(t) == r]
    if short:
        return min(short, key=len)
    exact = Fraction(r) / _PI_OVER_180
    for digits in range(17, 31):
        with decimal.localcontext() as ctx:
            ctx.prec = digits
            text = str(Decimal(exact.numerator) / Decimal(exact.denominator)).replace("E", "e")
        if _deg_to_rad(text) == r:
            return text
    raise ValueError(f"cannot write angle {r!r} exactly in degrees")  # pragma: no cover


def _fmt_opt(value) -> str:
    return "" if value is None else _fmt(value)


def _cell(text: str) -> str:
    text = str(text)
    if "\n" in text or "\r" in text:
        raise ValueError(f"cannot write a line break inside a cell: {text!r}")
    if text != text.strip():
        raise ValueError(f"cannot write a value with surrounding whitespace: {text!r}")
    if any(ch in text for ch in ',"') or text.startswith("#"):
        return '"' + text.replace('"', '""') + '"'
    return text


def _render(header, rows) -> str:
    lines = [",".join(_cell(c) for c in header)]
    lines.extend(",".join(_cell(c) for c in row) for row in rows)
    return "\n".join(lines) + "\n"


def _triple(values, fmt=_fmt):
    return ["", "", ""] if values is None else [fmt(v) for v in values]


def photo_file_text(file: str, project_path, folder) -> str:
    """The ``file`` cell of a photo path when the project is written to ``folder``.

    The rule of docs/project_format.md ("Photo paths"): ``file`` in memory is absolute or
    relative to the folder the project was read from (``project_path``).  It is written
    relative to ``folder`` where possible (``os.path.relpath``, same drive; ``/`` as the
    separator) and absolute otherwise.  A relative name whose photo is found neither at
    ``project_path/<file>`` nor at the legacy place ``project_path/images/<file>`` (or
    whose project folder is unknown, or that is written back to its own folder) is kept as
    given, so reading and writing a project without its photos changes nothing.

    Parameters
    ----------
    file : str
        ``Image.file`` ("" = no photo recorded).
    project_path : str or None
        Folder the relative paths refer to (``Project.path``).
    folder : str or None
        Folder being written (None: ``file`` is returned unchanged).
    """
    if not file or folder is None:
        return file or ""
    if os.path.isabs(file):
        path = file
    else:
        if project_path is None:
            return file
        base = os.path.abspath(os.fspath(project_path))
        if base == os.path.abspath(os.fspath(folder)):
            return file
        path = next((p for p in (os.path.join(base, file), os.path.join(base, "images", file))
                     if os.path.isfile(p)), None)
        if path is None:
            return file
    path, folder = os.path.abspath(path), os.path.abspath(os.fspath(folder))
    if os.path.splitdrive(path)[0].lower() != os.path.splitdrive(folder)[0].lower():
        return path
    return os.path.relpath(path, folder).replace(os.sep, "/")


#: the columns ``write_project`` writes to ``distances.csv``
_DISTANCE_HEADER = ("point1", "point2", "distance", "sigma")


def _render_project(project: Project, folder=None) -> dict[str, str]:
    """File name → CSV text for every file to write (photo paths relative to ``folder``)."""
    out = {}
    cams = list(project.cameras.values())
    with_pixel = any(c.pixel_size_mm is not None for c in cams)
    header = ["camera", "width", "height", "f", "cx", "cy", *DISTORTION_PARAMS]
    header += ["pixel_size_mm"] if with_pixel else []
    rows = []
    for c in cams:
        size = [str(int(v)) if float(v).is_integer() else _fmt(v) for v in (c.width, c.height)]
        row = [c.id, *size, _fmt(c.f), _fmt(c.cx), _fmt(c.cy)]
        row += [_fmt(getattr(c, n)) for n in DISTORTION_PARAMS]
        row += [_fmt_opt(c.pixel_size_mm)] if with_pixel else []
        rows.append(row)
    out[CAMERAS] = _render(header, rows)

    imgs = list(project.images.values())
    with_sX0 = any(i.sigma_X0 is not None for i in imgs)
    with_sopk = any(i.sigma_opk is not None for i in imgs)
    with_gnss = any(getattr(i, "X0_gnss", None) is not None for i in imgs)
    header = ["image", "camera", "file", "X0", "Y0", "Z0", "omega", "phi", "kappa"]
    header += ["sX0", "sY0", "sZ0"] if with_sX0 else []
    header += ["somega", "sphi", "skappa"] if with_sopk else []
    header += ["Xg", "Yg", "Zg"] if with_gnss else []
    rows = []
    for i in imgs:
        row = [i.id, i.camera, photo_file_text(i.file, project.path, folder),
               *_triple(i.X0), *_triple(i.opk, _fmt_deg)]
        row += _triple(i.sigma_X0) if with_sX0 else []
        row += _triple(i.sigma_opk, _fmt_deg) if with_sopk else []
        row += _triple(getattr(i, "X0_gnss", None) if i.sigma_X0 is not None else None) if with_gnss else []
        rows.append(row)
    out[IMAGES] = _render(header, rows)

    rows = []
    for p in project.points.values():
        xyz, sig = ["", "", ""], ["", "", ""]
        if p.role == "control":
            XYZ = np.asarray(p.XYZ, dtype=float).reshape(3)
            s = np.zeros(3) if p.sigma is None else np.asarray(p.sigma, dtype=float).reshape(3)
            for k in range(3):
                if math.isfinite(XYZ[k]) and math.isfinite(s[k]):  # else: axis not observed
                    xyz[k], sig[k] = _fmt(XYZ[k]), _fmt(s[k])
        else:
            xyz = _triple(p.XYZ)
            sig = _triple(p.sigma)
        rows.append([p.id, *xyz, *sig, p.role])
    out[POINTS] = _render(["point", "X", "Y", "Z", "sX", "sY", "sZ", "role"], rows)

    with_s = any(o.sigma is not None for o in project.observations)
    rows = []
    for o in project.observations:
        row = [o.image, o.point, _fmt(o.uv[0]), _fmt(o.uv[1])]
        row += (["", ""] if o.sigma is None else [_fmt(o.sigma[0]), _fmt(o.sigma[1])]) if with_s else []
        rows.append(row)
    out[OBSERVATIONS] = _render(["image", "point", "x", "y"] + (["sx", "sy"] if with_s else []), rows)

    if project.distances:
        rows = [[d.point1, d.point2, _fmt(d.distance), _fmt_opt(d.sigma)] for d in project.distances]
        out[DISTANCES] = _render(list(_DISTANCE_HEADER), rows)
    return out


def write_project(project: Project, folder) -> list[str]:
    """Write ``project`` as a project folder that :func:`read_project` reads back identically.

    Floats are written with ``repr`` precision (survey coordinates survive exactly), angles in
    degrees (chosen so they convert back to the identical radians).  The folder is created if
    needed.  Photo paths (``Image.file``) are written relative to ``folder`` where possible
    (:func:`photo_file_text`), so the project finds its photos after it is moved together
    with them.  All files are rendered and validated (by parsing them again) in memory first,
    then the folder's project files are replaced as one unit
    (:func:`engine.io.atomic.write_folder_transaction`: temporary files, a journal, the renames;
    a crash leaves exactly the old or exactly the new project, which :func:`read_project`
    completes), so an invalid project or a failed write never leaves half-written or mixed
    files.  Files of the folder that are not project files (photos, results) are never touched.

    ``distances.csv`` (docs/data_safety.md): written with the project's scale bars; a project
    without any writes none into a folder without one, and a header-only ``distances.csv`` over
    an existing one (so the folder reads back as this project; no file is ever deleted).

    Parameters
    ----------
    project : Project
    folder : str or os.PathLike

    Returns
    -------
    list of str
        Paths of the files written.

    Raises
    ------
    ValueError
        The project cannot be represented in the format (non-finite number, line break in an
        id, unknown camera reference, ...); nothing is written.
    OSError
        Writing failed; the previous files are left untouched (temporary files are removed).
    """
    from .atomic import write_folder_transaction

    folder = os.fspath(folder)
    texts = _render_project(project, folder)
    try:
        _parse_project(folder, {name: texts.get(name) for name in PROJECT_FILES})
    except InputError as exc:
        raise ValueError(f"project cannot be written: {exc}") from None
    if DISTANCES not in texts and os.path.isfile(os.path.join(folder, DISTANCES)):
        texts[DISTANCES] = _render(list(_DISTANCE_HEADER), [])
    return write_folder_transaction(folder, {name: texts[name] for name in PROJECT_FILES if name in texts})


# =============================================================================== point lists
def read_observations(path, project: Project) -> list[Observation]:
    """Image measurements from an ``observations.csv``-format file (any name) checked against
    ``project``'s images; errors name ``path`` and its line.  Points not in ``project`` are
    allowed (new tie points)."""
    path = os.fspath(path)
    texts = {name: text for name, text in _render_project(project).items() if name in (CAMERAS, IMAGES)}
    texts = {name: texts.get(name) for name in PROJECT_FILES}
    texts[OBSERVATIONS] = _load_text(path, required=True)
    return _parse_project(os.path.dirname(os.path.abspath(path)), texts, paths={OBSERVATIONS: path}).observations


def read_point_list(path, dims: int) -> tuple[list[str], np.ndarray, np.ndarray | None]:
    """Read a plain point list: rows ``id,x,y[,sigma]`` (dims=2) or ``id,X,Y,Z[,sigma]`` (dims=3).

    A header row is optional: the first non-comment row is a header when its second cell is
    not a number.  All rows must have the same number of cells, ``dims + 1`` or ``dims + 2``.
    ``#`` comment lines and blank lines are skipped (line numbers still count them).

    Parameters
    ----------
    path : str or os.PathLike
    dims : int
        2 or 3.

    Returns
    -------
    ids : list of str
        Point ids ``(N,)`` as written (``"007"`` stays ``"007"``).
    coords : ndarray, shape (N, dims), float64
    sigma : ndarray, shape (N,), float64, or None
        None when there is no σ column or it is blank in every row; otherwise every row needs
        a σ > 0.

    Raises
    ------
    InputError
        Missing file, wrong cell count, empty or duplicate id, text / NaN / inf in a number,
        partially blank or non-positive σ.
    """
    if dims not in (2, 3):
        raise ValueError(f"dims must be 2 or 3, got {dims!r}")
    path = os.fspath(path)
    text = _load_text(path, required=True)
    names = ["id", "x", "y"] if dims == 2 else ["id", "X", "Y", "Z"]
    records = list(_records(path, text))
    ncells = None
    if records:
        line, first = records[0]
        if len(first) not in (dims + 1, dims + 2):
            raise InputError(path, line, "row",
                             f"expected {dims + 1} or {dims + 2} cells, found {len(first)}")
        ncells = len(first)
        if not _NUMBER.match(first[1]) and not _NONFINITE.match(first[1]):
            records = records[1:]
            names = [c or d for c, d in zip(first, names + ["sigma"])]
            for i, name in enumerate(names):
                if name in names[:i]:
                    raise InputError(path, line, name,
                                     f"duplicate column (first is column {names.index(name) + 1})")
    if ncells == dims + 2 and len(names) == dims + 1:
        names.append("sigma")
    ids: list[str] = []
    coords: list[list[float]] = []
    sigma: list[tuple[_Row, float | None]] = []
    first_lines: dict[str, int] = {}
    for line, cells in records:
        if len(cells) != ncells:
            raise InputError(path, line, "row", f"expected {ncells} cells, found {len(cells)}")
        row = _Row(path, line, dict(zip(names, cells)))
        pid = row.ident(names[0])
        if pid in first_lines:
            raise row.error(names[0], f"duplicate point id '{pid}' (first on line {first_lines[pid]})")
        first_lines[pid] = line
        ids.append(pid)
        coords.append([row.number(n, required=True, bound=MAX_COORDINATE) for n in names[1:dims + 1]])
        if ncells == dims + 2:
            s = row.number(names[-1], check="positive")
            if s is not None:
                limits.check_sigma(path, line, names[-1], s, "m")
            sigma.append((row, s))
    xyz = np.array(coords, dtype=float).reshape(-1, dims)
    if not sigma or all(s is None for _, s in sigma):
        return ids, xyz, None
    for row, s in sigma:
        if s is None:
            raise row.error(names[-1], "missing value (give sigma on every row or on none)")
    return ids, xyz, np.array([s for _, s in sigma], dtype=float)
