"""Exterior orientation lists ``filename,x,y,z,omega,phi,kappa`` (orthority's CSV format).

The format orthority (and several drone tools) use for the exterior orientation of frames: a
header row naming at least ``filename, x, y, z, omega, phi, kappa`` (any order, any case), then
one row per photo; an optional ``camera`` column names its camera.  Positions are in metres of
the map frame, angles in degrees with orthority's convention, which is the engine's
ω-φ-κ (``R = Rx(ω) Ry(φ) Rz(κ)`` rotating the photo frame to world, docs/conventions.md).
Cells are separated by commas, semicolons, tabs or spaces (the separator and the quote
character, ``"`` or ``'``, are taken from the header line, as orthority writes either); ``#``
starts a comment line; blank lines are ignored.

The reader keeps to the limits of :mod:`engine.io.limits`: a regular file of at most
``MAX_BYTES["csv"]``, numbers of the accepted form, coordinates within ``±MAX_COORDINATE`` and
angles within ``±MAX_ANGLE_DEG``; every problem is an ``InputError(path, line, field, …)``.
"""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from . import limits

__all__ = ["ExteriorRow", "read_opk_csv"]

_NEED = ("filename", "x", "y", "z", "omega", "phi", "kappa")


@dataclass(frozen=True)
class ExteriorRow:
    """One photo of an OPK list.

    Attributes
    ----------
    name : str
        The ``filename`` cell (usually the photo's name without extension).
    X0 : (3,) float64
        Projection centre [m].
    opk : (3,) float64
        ω, φ, κ [rad].
    camera : str or None
        The ``camera`` cell when the file has that column.
    line : int
        The row's physical line in the file (1-based).
    """

    name: str
    X0: np.ndarray
    opk: np.ndarray
    camera: str | None
    line: int


def read_opk_csv(path) -> list[ExteriorRow]:
    """Read an exterior orientation list; rows in file order.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.

    Returns
    -------
    list of ExteriorRow

    Raises
    ------
    InputError
        ``<path>:<line>: <field>: <problem>``: not a regular file / too large (``file``), not
        UTF-8 or broken quoting (``row``), no header or a missing column (``header`` / the
        column), a wrong number of cells (``row``), a bad or out-of-range number (its column),
        an empty or repeated ``filename``.
    """
    path = os.fspath(path)
    data = limits.read_bounded(path, limits.MAX_BYTES["csv"], "exterior orientation file not found")
    try:
        lines = data.decode("utf-8-sig").splitlines()
    except UnicodeDecodeError as e:
        raise InputError(path, data[:e.start].count(b"\n") + 1, "row", "not UTF-8 text") from None
    rows = []
    first = next((ln.strip() for ln in lines if ln.strip() and not ln.lstrip().startswith("#")), "")
    sep = next((c for c in (",", ";", "\t") if c in first), " ")
    quote = "'" if first.startswith("'") else '"'
    try:
        reader = csv.reader(lines, delimiter=sep, quotechar=quote, skipinitialspace=sep == " ")
        for number, cells in enumerate(reader, start=1):
            if cells and any(c.strip() for c in cells) and not cells[0].lstrip().startswith("#"):
                rows.append((number, [c.strip() for c in cells]))
    except csv.Error as e:
        raise InputError(path, None, "row", f"broken CSV quoting ({e})") from None
    if not rows:
        raise InputError(path, None, "header", "empty file (expected a header " + ",".join(_NEED) + ")")
    line, header = rows[0]
    low = [h.lower() for h in header]
    for name in _NEED:
        if name not in low:
            raise InputError(path, line, name, "missing column (header must contain " + ",".join(_NEED) + ")")
    if len(set(low)) != len(low):
        raise InputError(path, line, "header", "a column name appears twice")
    col = {name: low.index(name) for name in low}
    out, seen = [], {}
    for line, cells in rows[1:]:
        if len(cells) != len(header):
            raise InputError(path, line, "row", f"expected {len(header)} cells, found {len(cells)}")
        name = cells[col["filename"]]
        if not name:
            raise InputError(path, line, "filename", "missing value")
        if name in seen:
            raise InputError(path, line, "filename", f"duplicate '{name}' (first on line {seen[name]})")
        seen[name] = line
        X0 = [limits.check_range(path, line, k, limits.parse_float(path, line, k, cells[col[k]]),
                                 -limits.MAX_COORDINATE, limits.MAX_COORDINATE, "m") for k in "xyz"]
        opk = [limits.check_range(path, line, k, limits.parse_float(path, line, k, cells[col[k]]),
                                  -limits.MAX_ANGLE_DEG, limits.MAX_ANGLE_DEG, "°")
               for k in ("omega", "phi", "kappa")]
        camera = (cells[col["camera"]] or None) if "camera" in col else None
        out.append(ExteriorRow(name, np.array(X0, float), np.radians(np.array(opk, float)), camera, line))
    return out
