"""Float64 scene origin offset stored on the scene (no bpy import needed here).

Blender keeps object transforms and ``FloatProperty`` values in float32 (~7 significant
digits), which would destroy millimetres of survey coordinates such as
X = 4 213 013.123 m.  The add-on therefore keeps every Blender location relative to a
float64 *scene origin* (``blender = world − origin``, see :mod:`engine.geometry.blender_frame`).

The origin itself must survive a save/load cycle at full float64 precision, so it is stored
as text: ``scene.pglab.origin_repr`` holds ``repr()`` of the three components separated by
single spaces (``repr`` of a Python float round-trips exactly).  An empty string means
"no origin chosen yet".
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["has_origin", "get_origin", "set_origin", "clear_origin", "format_origin",
           "encode_origin", "decode_origin"]


def encode_origin(xyz) -> str:
    """Three finite floats → the exact text stored in ``origin_repr``."""
    vals = [float(v) for v in np.asarray(xyz, dtype=float).reshape(-1)]
    if len(vals) != 3:
        raise ValueError(f"scene origin needs 3 components, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"scene origin must be finite, got {vals!r}")
    return " ".join(repr(v) for v in vals)


def decode_origin(text: str) -> np.ndarray:
    """Inverse of :func:`encode_origin`; empty text → ``(0, 0, 0)``."""
    text = (text or "").strip()
    if not text:
        return np.zeros(3)
    parts = text.split()
    if len(parts) != 3:
        raise ValueError(f"stored scene origin {text!r} does not have 3 components")
    return np.array([float(p) for p in parts], dtype=np.float64)


def has_origin(scene) -> bool:
    """True when an origin has been chosen for this scene."""
    return bool(scene.pglab.origin_repr.strip())


def get_origin(scene) -> np.ndarray:
    """The scene origin offset as a float64 ``(3,)`` array (zeros when none is set)."""
    return decode_origin(scene.pglab.origin_repr)


def set_origin(scene, xyz) -> None:
    """Store ``xyz`` (3 floats, world coordinates) as the scene origin at full precision."""
    scene.pglab.origin_repr = encode_origin(xyz)


def clear_origin(scene) -> None:
    """Forget the scene origin (the next import chooses a new one)."""
    scene.pglab.origin_repr = ""


def format_origin(scene, decimals: int = 4) -> str:
    """Human readable origin for the UI, e.g. ``"4213000.0000, 3182000.0000, 0.0000"``."""
    if not has_origin(scene):
        return "not set"
    try:
        o = get_origin(scene)
    except ValueError:
        return "invalid"
    return ", ".join(f"{v:.{decimals}f}" for v in o)
