"""SVG of 2D polylines at a drawing scale (sections, outlines), sized in millimetres on paper.

Coordinates as :mod:`engine.io.dxf`: metres in the drawing's 2D frame (drawing right ``u``,
drawing up ``v``), on paper ``1000 · u / scale`` mm (``scale=None``: 1 m = 1000 mm, i.e. 1:1).
SVG's y axis points down, so ``y_svg = top − v_mm``; the sheet (``width``/``height`` in mm,
``viewBox`` in mm) is the extent of the polylines plus ``margin_mm``.  Closed polylines are
``<polygon>`` elements, open ones ``<polyline>``; no fill, stroke ``stroke_mm`` wide.  The file
is written atomically.
"""
from __future__ import annotations

import math
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from ..errors import InputError
from .atomic import write_files_atomically
from .dxf import paper_polylines

__all__ = ["svg_text", "write_svg"]


def _f(v: float) -> str:
    return repr(round(float(v), 6))


def svg_text(polylines, scale: float | None = None, margin_mm: float = 5.0, stroke_mm: float = 0.25,
             title: str = "") -> str:
    """The SVG document as text (arguments as :func:`write_svg`)."""
    for name, v in (("margin_mm", margin_mm), ("stroke_mm", stroke_mm)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise InputError("<svg>", None, name, f"{v!r}: must be a number ≥ 0 [mm]")
    lines, closed = paper_polylines(polylines, scale, "<svg>")
    f = 1.0 if scale is not None else 1000.0  # paper_polylines gives metres for scale None
    lines = [a * f for a in lines]
    allp = np.concatenate(lines) if lines else np.zeros((1, 2))
    lo, hi = allp.min(axis=0) - margin_mm, allp.max(axis=0) + margin_mm
    w, h = max(hi[0] - lo[0], 1e-3), max(hi[1] - lo[1], 1e-3)
    out = ['<?xml version="1.0" encoding="UTF-8"?>\n',
           f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{_f(w)}mm" height="{_f(h)}mm" '
           f'viewBox="0 0 {_f(w)} {_f(h)}">\n']
    if title:
        out.append(f"<title>{escape(title)}</title>\n")
    out.append(f'<g fill="none" stroke="black" stroke-width={quoteattr(_f(stroke_mm))} '
               'stroke-linejoin="round" stroke-linecap="round">\n')
    for a, c in zip(lines, closed):
        pts = " ".join(f"{_f(x - lo[0])},{_f(hi[1] - y)}" for x, y in a)
        out.append(f'<{"polygon" if c else "polyline"} points="{pts}"/>\n')
    out.append("</g>\n</svg>\n")
    return "".join(out)


def write_svg(path, polylines, scale: float | None = None, margin_mm: float = 5.0, stroke_mm: float = 0.25,
              title: str = "") -> list[str]:
    """Write polylines as an SVG drawing at 1:``scale`` (atomically).

    Parameters
    ----------
    path : str or path-like
    polylines : sequence of array_like, each shape (K, 2) or (K, 3)
        Drawing coordinates [m]; a closed polyline repeats its first point as its last.
    scale : float or None
        Scale denominator (1:``scale``); None = 1:1.
    margin_mm, stroke_mm : float
        Sheet margin around the extent and line width, in mm on paper.
    title : str
        Optional ``<title>``.

    Returns
    -------
    list of str
        The path written.
    """
    return write_files_atomically({path: svg_text(polylines, scale, margin_mm, stroke_mm, title)})
