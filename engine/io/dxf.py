"""ASCII DXF (R12, ``AC1009``) of 2D polylines at a drawing scale: sections and outlines.

The polylines are 2D coordinates in metres in the frame of their drawing (for a section the
section plane's ``(u, v)``: :mod:`engine.surface.section`).  On the sheet they become
millimetres at 1:``scale`` (``x_mm = 1000 · u / scale``); ``scale=None`` writes real size in
metres.  The header states the unit (``$INSUNITS`` 4 = mm or 6 = m, ``$MEASUREMENT`` 1 =
metric) and the extent (``$EXTMIN``/``$EXTMAX``).

Entities: a two-point polyline is a ``LINE``; longer ones a ``POLYLINE`` (flag 1 = closed
when the polyline repeats its first point as its last, that point then written once) with
its ``VERTEX`` entities and ``SEQEND``; all on one layer.  Numbers are written with 17
significant digits (``repr`` of the float), so coordinates survive a round trip exactly.
The file is written atomically (:mod:`engine.io.atomic`).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from .atomic import write_files_atomically

__all__ = ["paper_polylines", "dxf_text", "write_dxf", "UNITS_MM", "UNITS_M"]

#: ``$INSUNITS`` codes of the units written
UNITS_MM, UNITS_M = 4, 6


def paper_polylines(polylines, scale: float | None, owner: str = "<drawing>"):
    """Polylines on paper: ``(K, 2)`` arrays in mm at 1:``scale`` (metres for None), closed flags.

    Parameters
    ----------
    polylines : sequence of array_like, each shape (K, 2) or (K, 3)
        Drawing coordinates [m] (a third column is ignored); a closed polyline repeats its
        first point as its last.
    scale : float or None
        Scale denominator (e.g. 50 for 1:50), > 0.
    owner : str
        File name for the error messages.

    Returns
    -------
    (list of ndarray, list of bool)
        Open polylines as given; closed ones without the repeated last point.

    Raises
    ------
    InputError
        A bad scale, a polyline with fewer than 2 points or non-finite coordinates.
    """
    if scale is not None and not (isinstance(scale, (int, float, np.integer, np.floating))
                                  and math.isfinite(scale) and scale > 0):
        raise InputError(owner, None, "scale", f"{scale!r}: the scale denominator must be a positive number")
    f = 1.0 if scale is None else 1000.0 / float(scale)
    lines, closed = [], []
    for i, q in enumerate(polylines):
        a = np.asarray(q, float)
        if a.ndim != 2 or a.shape[1] < 2 or len(a) < 2:
            raise InputError(owner, None, f"polyline {i}", f"expected shape (K ≥ 2, 2), got {a.shape}")
        a = a[:, :2]
        if not np.all(np.isfinite(a)):
            raise InputError(owner, None, f"polyline {i}", "a coordinate is not finite")
        c = len(a) >= 4 and bool(np.array_equal(a[0], a[-1]))
        lines.append((a[:-1] if c else a) * f)
        closed.append(c)
    return lines, closed


def _pairs(*items) -> str:
    return "".join(f"{code}\n{value}\n" for code, value in items)


def _num(v: float) -> str:
    return repr(float(v))


def dxf_text(polylines, scale: float | None = None, layer: str = "SECTION") -> str:
    """The DXF file as text (see the module docstring; arguments as :func:`write_dxf`)."""
    if not isinstance(layer, str) or not layer or any(c in layer for c in '<>/\\":;?*|=`\n\r'):
        raise InputError("<dxf>", None, "layer", f"{layer!r}: not a valid DXF layer name")
    lines, closed = paper_polylines(polylines, scale, "<dxf>")
    allp = np.concatenate(lines) if lines else np.zeros((1, 2))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    out = [_pairs((0, "SECTION"), (2, "HEADER"), (9, "$ACADVER"), (1, "AC1009"),
                  (9, "$INSUNITS"), (70, UNITS_M if scale is None else UNITS_MM), (9, "$MEASUREMENT"), (70, 1),
                  (9, "$EXTMIN"), (10, _num(lo[0])), (20, _num(lo[1])), (30, "0.0"),
                  (9, "$EXTMAX"), (10, _num(hi[0])), (20, _num(hi[1])), (30, "0.0"), (0, "ENDSEC")),
           _pairs((0, "SECTION"), (2, "TABLES"), (0, "TABLE"), (2, "LAYER"), (70, 1),
                  (0, "LAYER"), (2, layer), (70, 0), (62, 7), (6, "CONTINUOUS"), (0, "ENDTAB"), (0, "ENDSEC")),
           _pairs((0, "SECTION"), (2, "ENTITIES"))]
    for a, c in zip(lines, closed):
        if len(a) == 2 and not c:
            out.append(_pairs((0, "LINE"), (8, layer), (10, _num(a[0, 0])), (20, _num(a[0, 1])), (30, "0.0"),
                              (11, _num(a[1, 0])), (21, _num(a[1, 1])), (31, "0.0")))
            continue
        out.append(_pairs((0, "POLYLINE"), (8, layer), (66, 1), (10, "0.0"), (20, "0.0"), (30, "0.0"),
                          (70, 1 if c else 0)))
        out.extend(_pairs((0, "VERTEX"), (8, layer), (10, _num(x)), (20, _num(y)), (30, "0.0")) for x, y in a)
        out.append(_pairs((0, "SEQEND"), (8, layer)))
    out.append(_pairs((0, "ENDSEC"), (0, "EOF")))
    return "".join(out)


def write_dxf(path, polylines, scale: float | None = None, layer: str = "SECTION") -> list[str]:
    """Write polylines as an ASCII DXF R12 file (atomically).

    Parameters
    ----------
    path : str or path-like
    polylines : sequence of array_like, each shape (K, 2) or (K, 3)
        Drawing coordinates [m] (e.g. :func:`engine.surface.section.section_2d`); a closed
        polyline repeats its first point as its last.
    scale : float or None
        Drawing scale denominator: coordinates in mm on paper at 1:``scale``; None = metres.
    layer : str
        Layer of every entity.

    Returns
    -------
    list of str
        The path written.

    Raises
    ------
    InputError
        A bad scale, layer name or polyline.
    """
    return write_files_atomically({path: dxf_text(polylines, scale, layer)})
