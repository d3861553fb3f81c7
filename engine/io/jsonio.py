"""JSON output of the engine's results: the one converter and the one atomic JSON writer.

Every front end that writes engine results as JSON (the ``pglab`` commands, the Blender add-on,
the HTML report's tables, the sample pipeline) serialises through :func:`json_default`:

* numpy arrays → nested lists, numpy scalars → Python numbers / bools;
* an object with a ``to_dict()`` method (the engine's result dataclasses) → that dict;
* ``os.PathLike`` → its path text;
* anything else raises ``TypeError`` (as ``json.dumps`` does): a result never turns into an
  unreadable ``repr`` silently.

:func:`dumps` gives the text; with ``strict=True`` non-finite floats (NaN, ±inf, which ``json``
writes as the non-standard ``NaN`` / ``Infinity``) become ``null``.  :func:`write_json` writes
a file atomically (:func:`engine.io.atomic.write_files_atomically`: a failure never leaves a
half-written file).
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from .atomic import write_files_atomically

__all__ = ["json_default", "finite_json", "dumps", "write_json"]


def json_default(o):
    """``json.dumps(default=…)`` of the engine: numpy arrays and scalars, ``to_dict()`` objects
    and paths (module docstring); raises ``TypeError`` for anything else."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    to_dict = getattr(o, "to_dict", None)
    if callable(to_dict):
        return to_dict()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def finite_json(o):
    """``o`` (already JSON types: dict, list, tuple, float, …) with every non-finite float
    replaced by None and every dict key as text (strict JSON)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): finite_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_json(v) for v in o]
    return o


def dumps(data, *, indent: int | None = None, strict: bool = False) -> str:
    """JSON text of ``data`` through :func:`json_default`.

    Parameters
    ----------
    data
        Anything :func:`json_default` converts (nested).
    indent : int, optional
        As ``json.dumps``.
    strict : bool
        Write NaN and ±inf as ``null`` (strict JSON) instead of ``NaN`` / ``Infinity``.
    """
    if strict:
        data = finite_json(json.loads(json.dumps(data, default=json_default)))
        return json.dumps(data, indent=indent, allow_nan=False)
    return json.dumps(data, indent=indent, default=json_default)


def write_json(path, data, *, indent: int | None = 2, strict: bool = False) -> str:
    """Write :func:`dumps` ``(data)`` plus a newline to ``path`` atomically; returns the path."""
    write_files_atomically({path: dumps(data, indent=indent, strict=strict) + "\n"})
    return os.fspath(path)
