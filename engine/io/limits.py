"""The limits every reader enforces, and the helpers that enforce them.

Every reader of :mod:`engine.io` (and the photo loader :mod:`engine.workflows.photos`) turns
every malformed input into :class:`~engine.errors.InputError` in bounded time and memory.  The
rules, stated once here and in docs/project_format.md ("Limits"):

* **Regular files only.**  A FIFO, a device (``/dev/zero``), a socket or a directory is refused
  with field ``file`` before it is opened (opening a FIFO would block), and so is a file larger
  than the limit of its kind (:data:`MAX_BYTES`).  Compressed files are limited by their
  *decompressed* size too.
* **Numbers** are at most :data:`MAX_NUMBER_CHARS` characters with an exponent of at most
  :data:`MAX_EXPONENT_DIGITS` digits (``1e-100000000`` and 5000-digit integers are refused at
  once instead of building huge exact values), and finite.
* **Magnitudes**: coordinates and positions within ±:data:`MAX_COORDINATE` m; image sizes
  integers in ``[1, MAX_IMAGE_SIDE]``; ``0 < f ≤ MAX_F_FACTOR·max(W, H)``;
  ``|cx| ≤ MAX_PP_FACTOR·W``, ``|cy| ≤ MAX_PP_FACTOR·H``; dimensionless distortion
  coefficients within ±:data:`MAX_DISTORTION`, the pixel ones (``b1``, ``b2``) within
  ``±MAX_F_FACTOR·max(W, H)``; angles within ±:data:`MAX_ANGLE_DEG`; image measurements within
  ``[−m, W + m] × [−m, H + m]`` with the margin ``m = OBSERVATION_MARGIN·max(W, H)``.
* **σ** (standard deviations): finite and, when not 0 where the format gives 0 a meaning
  ("fixed"), within ``[floor, ceiling]`` of their unit (:data:`SIGMA_RANGE`), so that no weight
  ``1/σ²`` overflows.

The numeric constants are the one source of these limits; the readers import them.
"""
from __future__ import annotations

import bz2
import lzma
import math
import os
import re
import stat
import zlib

from ..errors import InputError

__all__ = [
    "MAX_BYTES", "MAX_NUMBER_CHARS", "MAX_EXPONENT_DIGITS", "MAX_COORDINATE", "MAX_IMAGE_SIDE",
    "MAX_F_FACTOR", "MAX_PP_FACTOR", "MAX_DISTORTION", "MAX_ANGLE_DEG", "OBSERVATION_MARGIN",
    "SIGMA_RANGE", "MAX_PHOTO_PIXELS", "MAX_RASTER_BYTES", "MAX_COUNT",
    "check_regular_file", "read_bounded", "decompress_bounded", "number_problem", "parse_float",
    "check_range", "check_sigma", "check_camera", "check_uv", "is_number_text",
    "NUMBER_TEXT", "NONFINITE_TEXT",
]

_MiB = 1 << 20
#: Largest accepted file per kind [bytes] (decompressed size for compressed text files).
MAX_BYTES = {
    "csv": 256 * _MiB,        # project folder files, point lists, gcp_list.txt, geo.txt
    "bundle": 2048 * _MiB,    # BAL, Bundler, COLMAP text (decompressed)
    "ply": 4096 * _MiB,       # point clouds and meshes
    "tiff": 4096 * _MiB,      # GeoTIFF DEMs and orthophotos (the file)
    "photo": 1024 * _MiB,     # one photo file (or its mask, engine.io.masks)
    "json": 64 * _MiB,        # side-cars and other JSON
    "world": 1 * _MiB,        # world files, .prj
}
#: Longest accepted number text [characters].
MAX_NUMBER_CHARS = 64
#: Most digits of a decimal exponent (``1e999`` is the largest exponent written out).
MAX_EXPONENT_DIGITS = 3
#: Largest accepted |coordinate| of an object point, projection centre or distance [m].
MAX_COORDINATE = 1e8
#: Largest image width / height [px].
MAX_IMAGE_SIDE = 10 ** 6
#: ``f ≤ MAX_F_FACTOR · max(W, H)`` (and ``|b1|, |b2|`` likewise) [px].
MAX_F_FACTOR = 1e3
#: ``f ≥ MIN_F_FACTOR · max(W, H)`` [px]: a field of view below 180° by a margin (f = 0.64 px on
#: a 640 px photo is already a 179.8° view).
MIN_F_FACTOR = 1e-3
#: ``|cx| ≤ MAX_PP_FACTOR · W``, ``|cy| ≤ MAX_PP_FACTOR · H``.
MAX_PP_FACTOR = 10.0
#: Largest |k1|, |k2|, |k3|, |p1|, |p2| (dimensionless).
MAX_DISTORTION = 1e3
#: Largest |ω|, |φ|, |κ| [degrees].
MAX_ANGLE_DEG = 1e4
#: Image measurements may lie this fraction of ``max(W, H)`` outside the photo.
OBSERVATION_MARGIN = 0.5
#: ``(floor, ceiling)`` of a σ by unit; a σ below the floor would be a near-infinite weight.
SIGMA_RANGE = {
    "px": (1e-6, 1e6),      # image measurements
    "m": (1e-9, 1e8),       # coordinates, positions, distances
    "deg": (1e-9, 360.0),   # angles (files: degrees)
    "rad": (1e-9 * math.pi / 180, 2 * math.pi),
}
#: Largest photo [pixels] the loader decodes: Pillow's decompression-bomb error limit
#: (2 × its default ``MAX_IMAGE_PIXELS``), here for every format, TIFF included.
MAX_PHOTO_PIXELS = 2 * 89_478_485
#: Largest decoded GeoTIFF raster [bytes].
MAX_RASTER_BYTES = 4096 * _MiB
#: Largest element / record count announced by a header (a count is also checked against the
#: file size where the format allows it).
MAX_COUNT = 10 ** 9

#: A decimal number text (length and exponent limits aside); the one pattern of the text readers.
NUMBER_TEXT = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
NONFINITE_TEXT = re.compile(r"[+-]?(?:nan|inf|infinity)\Z", re.IGNORECASE)
_EXPONENT = re.compile(r"[eE][+-]?(\d+)\Z")


# ================================================================================= files
def check_regular_file(path, max_bytes: int, missing: str = "file does not exist") -> int:
    """Size [bytes] of ``path`` after checking that it is a regular file within ``max_bytes``.

    Nothing is opened: a FIFO would block in ``open``.  Symbolic links are followed (a link to
    ``/dev/zero`` is a device).

    Raises
    ------
    InputError
        ``(path, None, "file", …)``: missing (``missing``), a directory, not a regular file
        (FIFO, device, socket), unreadable metadata, or larger than ``max_bytes``.
    """
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, None, "file", missing) from None
    except (OSError, ValueError) as exc:
        raise InputError(path, None, "file", f"cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, None, "file", "is a directory, expected a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, None, "file", "is not a regular file (FIFO, device or socket); "
                                             "only regular files are read")
    if st.st_size > max_bytes:
        raise InputError(path, None, "file", f"is {st.st_size} bytes, larger than the limit of "
                                             f"{max_bytes} bytes for this kind of file")
    return int(st.st_size)


def read_bounded(path, max_bytes: int, missing: str = "file does not exist") -> bytes:
    """All bytes of a regular file of at most ``max_bytes`` (:func:`check_regular_file`)."""
    path = os.fspath(path)
    check_regular_file(path, max_bytes, missing)
    try:
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise InputError(path, None, "file", f"cannot be read ({exc.strerror or exc})") from None
    if len(data) > max_bytes:  # grew since the check
        raise InputError(path, None, "file", f"larger than the limit of {max_bytes} bytes")
    return data


def decompress_bounded(path: str, data: bytes, max_bytes: int) -> bytes:
    """``data`` decompressed when it starts with a bzip2 / gzip / xz magic, else unchanged.

    The output is limited to ``max_bytes`` (a decompression bomb is refused, not expanded).
    """
    for magic, name in ((b"BZh", "bzip2"), (b"\x1f\x8b", "gzip"), (b"\xfd7zXZ\x00", "xz")):
        if data.startswith(magic):
            break
    else:
        return data
    out = bytearray()
    rest = data
    try:
        while rest:  # concatenated streams
            if name == "bzip2":
                d = bz2.BZ2Decompressor()
            elif name == "xz":
                d = lzma.LZMADecompressor()
            else:
                d = zlib.decompressobj(16 + zlib.MAX_WBITS)
            if name == "gzip":
                chunk = d.decompress(rest, max_bytes + 1 - len(out))
                out += chunk
                if len(out) > max_bytes:
                    break
                if not d.eof:
                    if d.unconsumed_tail:
                        break  # more output than allowed
                    raise EOFError("compressed file ended before the end-of-stream marker")
                rest = d.unused_data
            else:
                out += d.decompress(rest, max_length=max_bytes + 1 - len(out))
                if len(out) > max_bytes:
                    break
                if not d.eof:
                    if not d.needs_input:
                        break  # output limit reached
                    raise EOFError("compressed file ended before the end-of-stream marker")
                rest = d.unused_data
            if rest and not rest.startswith(magic):
                break  # trailing garbage after the last stream is ignored, as by the tools
    except (OSError, EOFError, ValueError, lzma.LZMAError, zlib.error) as exc:
        raise InputError(path, None, "file", f"corrupt {name} data ({exc})") from None
    if len(out) > max_bytes:
        raise InputError(path, None, "file", f"decompresses to more than the limit of {max_bytes} bytes")
    return bytes(out)


# ================================================================================ numbers
def is_number_text(text: str) -> bool:
    """True if ``text`` is a decimal number within the length and exponent limits."""
    if len(text) > MAX_NUMBER_CHARS or not NUMBER_TEXT.match(text):
        return False
    m = _EXPONENT.search(text)
    return m is None or len(m.group(1).lstrip("0")) <= MAX_EXPONENT_DIGITS


def number_problem(text: str) -> str:
    """Why ``text`` is not an accepted number (the problem of an InputError)."""
    shown = text if len(text) <= 40 else text[:20] + "…" + text[-8:]
    if len(text) > MAX_NUMBER_CHARS:
        return f"'{shown}' is longer than {MAX_NUMBER_CHARS} characters (not an accepted number)"
    if NONFINITE_TEXT.match(text):
        return f"'{shown}' is not a finite number"
    if NUMBER_TEXT.match(text):
        m = _EXPONENT.search(text)
        if m is not None and len(m.group(1).lstrip("0")) > MAX_EXPONENT_DIGITS:
            return f"'{shown}': exponent of more than {MAX_EXPONENT_DIGITS} digits (not an accepted number)"
        return f"'{shown}' is not a finite number"
    return f"'{shown}' is not a number"


def parse_float(file, line, field: str, text: str) -> float:
    """Finite float of a decimal number text within the limits, else InputError."""
    if is_number_text(text):
        value = float(text)
        if math.isfinite(value):
            return value
    raise InputError(file, line, field, number_problem(text))


def check_range(file, line, field: str, value: float, lo: float, hi: float, what: str = "") -> float:
    """``value`` if ``lo ≤ value ≤ hi`` (and finite), else InputError."""
    if not (math.isfinite(value) and lo <= value <= hi):
        unit = f" {what}" if what else ""
        raise InputError(file, line, field, f"{value!r} is outside the accepted range "
                                            f"[{lo:g}, {hi:g}]{unit}")
    return value


def check_sigma(file, line, field: str, value: float, unit: str, zero_ok: bool = False) -> float:
    """A σ in ``unit`` (key of :data:`SIGMA_RANGE`): finite, within its floor and ceiling.

    ``zero_ok``: 0 is accepted (it means "fixed" in the formats that say so).
    """
    lo, hi = SIGMA_RANGE[unit]
    if zero_ok and value == 0:
        return 0.0
    if not math.isfinite(value) or value < 0:
        raise InputError(file, line, field, f"a standard deviation must be finite and not negative (got {value!r})")
    if value == 0:
        raise InputError(file, line, field, "must be positive (got 0): a standard deviation of 0 is an infinite weight")
    if not lo <= value <= hi:
        raise InputError(file, line, field, f"standard deviation {value!r} {unit} outside the accepted "
                                            f"range [{lo:g}, {hi:g}] {unit}")
    return float(value)


def check_camera(file, line, W, H, f, cx, cy, dist: dict | None = None, fields: dict | None = None) -> None:
    """Check a camera's size, principal distance, principal point and distortion.

    ``W``, ``H`` integers in ``[1, MAX_IMAGE_SIDE]``;
    ``MIN_F_FACTOR·max(W, H) ≤ f ≤ MAX_F_FACTOR·max(W, H)``;
    ``|cx| ≤ MAX_PP_FACTOR·W``, ``|cy| ≤ MAX_PP_FACTOR·H``; distortion coefficients ``k*``,
    ``p*`` within ±:data:`MAX_DISTORTION`, ``b1``, ``b2`` within ``±MAX_F_FACTOR·max(W, H)``.
    ``fields`` renames the reported fields (default ``width height f cx cy`` and the
    coefficient names).
    """
    name = {"width": "width", "height": "height", "f": "f", "cx": "cx", "cy": "cy"}
    name.update(fields or {})
    for key, v in (("width", W), ("height", H)):
        if not (float(v).is_integer() and 1 <= v <= MAX_IMAGE_SIDE):
            raise InputError(file, line, name[key], f"image size {v!r} is not an integer in "
                                                    f"[1, {MAX_IMAGE_SIDE}] px")
    side = max(W, H)
    fmin, fmax = MIN_F_FACTOR * side, MAX_F_FACTOR * side
    if not (math.isfinite(f) and fmin <= f <= fmax):
        raise InputError(file, line, name["f"], f"principal distance {f!r} px outside [{fmin:g}, {fmax:g}] "
                                                f"({MIN_F_FACTOR:g} … {MAX_F_FACTOR:g} × the larger image side)")
    check_range(file, line, name["cx"], cx, -MAX_PP_FACTOR * W, MAX_PP_FACTOR * W, "px")
    check_range(file, line, name["cy"], cy, -MAX_PP_FACTOR * H, MAX_PP_FACTOR * H, "px")
    for key, v in (dist or {}).items():
        bound = fmax if key in ("b1", "b2") else MAX_DISTORTION
        check_range(file, line, name.get(key, key), v, -bound, bound)


def check_uv(file, line, fields, uv, W, H) -> None:
    """Image measurement ``uv`` (u, v) px within the photo ``W × H`` plus the margin."""
    m = OBSERVATION_MARGIN * max(W, H)
    for field, value, size in zip(fields, uv, (W, H)):
        if not (math.isfinite(value) and -m <= value <= size + m):
            raise InputError(file, line, field, f"{value!r} px is outside the photo [0, {size:g}] "
                                                f"by more than the margin of {m:g} px")
