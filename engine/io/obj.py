"""Wavefront OBJ text: vertex coordinates shifted or replaced in float64, the rest kept as written.

Used to turn an OBJ written in local (scene) coordinates into one holding full world
coordinates (the Blender add-on's ``coordinates='WORLD'`` export): float32 exporters lose
millimetres at survey coordinates, the text rewritten here keeps 6 decimals (µm).

Only the geometric vertex lines ``v x y z [w | r g b]`` are touched (the trailing values are
kept as written); every other line (``vt``, ``vn``, ``f``, ``o``, ``usemtl``, comments …) is copied
unchanged.  A malformed vertex line raises :class:`engine.errors.InputError` naming ``source``
and the 1-based line.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from .sidecar import finite_origin

__all__ = ["offset_obj_text", "replace_obj_vertices"]


def _vertex_tokens(line: str, source: str, lineno: int):
    """``(xyz (3,), trailing tokens)`` of a ``v`` line; InputError when it is malformed."""
    parts = line.split()
    if len(parts) < 4:
        raise InputError(source, lineno, "v", f"expected 'v x y z', got {line.strip()[:60]!r}")
    try:
        xyz = np.array([float(p) for p in parts[1:4]])
    except ValueError:
        raise InputError(source, lineno, "v", f"{' '.join(parts[1:4])[:60]!r}: not three numbers") from None
    if not np.all(np.isfinite(xyz)):
        raise InputError(source, lineno, "v", f"{' '.join(parts[1:4])!r}: not finite")
    return xyz, parts[4:]


def _v_line(xyz, rest) -> str:
    x, y, z = (float(v) for v in xyz)
    return f"v {x:.6f} {y:.6f} {z:.6f}{' ' + ' '.join(rest) if rest else ''}\n"


def _is_vertex(line: str) -> bool:
    parts = line.split(None, 1)
    return bool(parts) and parts[0] == "v"


def offset_obj_text(text: str, origin, source: str = "<obj>") -> str:
    """Add ``origin (3,)`` to every ``v x y z`` line (float64, 6 decimals).

    Parameters
    ----------
    text : str
        OBJ file content.
    origin : (3,)
        Added to every vertex (e.g. the Blender scene origin: world = scene + origin).
    source : str
        File name for error messages.
    """
    o = finite_origin(origin)
    out = []
    for k, line in enumerate(text.splitlines(keepends=True)):
        if _is_vertex(line):
            xyz, rest = _vertex_tokens(line, source, k + 1)
            line = _v_line(xyz + o, rest)
        out.append(line)
    return "".join(out)


def replace_obj_vertices(text: str, vertices: dict, source: str = "<obj>") -> str | None:
    """Replace the ``v`` lines of every ``o`` section by given coordinates (float64, 6 decimals).

    Parameters
    ----------
    text : str
        OBJ file content with one ``o NAME`` section per object, its ``v`` lines in the
        object's vertex order (as Blender's OBJ exporter writes them without modifiers).
    vertices : dict
        ``{object name: (N, 3) float64}`` the new coordinates (e.g. world coordinates computed
        in float64).  Names are compared with spaces written as ``_`` (as exporters do).
    source : str
        File name for error messages.

    Returns
    -------
    str or None
        The rewritten text; None when the file does not match ``vertices`` (other objects,
        other vertex counts, vertex lines outside an ``o`` section) — the caller then falls
        back, e.g. to :func:`offset_obj_text`.
    """
    wanted = {}
    for name, V in vertices.items():
        W = np.asarray(V, float)
        if W.ndim != 2 or W.shape[1] != 3 or not np.all(np.isfinite(W)):
            raise InputError("<vertices>", None, str(name), f"expected finite (N, 3) coordinates, got {W.shape}")
        wanted[str(name).replace(" ", "_")] = W
    lines = text.splitlines(keepends=True)
    sections: dict[str, list] = {}
    current = None
    for k, line in enumerate(lines):
        if line.startswith("o ") or line.rstrip("\r\n") == "o":
            current = line[2:].strip().replace(" ", "_")
            sections.setdefault(current, [])
        elif _is_vertex(line):
            if current is None:
                return None
            sections[current].append(k)
    if set(sections) != set(wanted) or any(len(idx) != len(wanted[n]) for n, idx in sections.items()):
        return None
    for name, idx in sections.items():
        for k, xyz in zip(idx, wanted[name]):
            _, rest = _vertex_tokens(lines[k], source, k + 1)
            lines[k] = _v_line(xyz, rest)
    return "".join(lines)
