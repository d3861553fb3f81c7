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
half-written file).  :func:`read_json` is the one bounded JSON reader (a regular file of at most
``limits.MAX_BYTES["json"]`` bytes, strict JSON: no NaN / Infinity, numbers of at most
``limits.MAX_NUMBER_CHARS`` characters, nesting of at most :data:`MAX_JSON_DEPTH` levels).
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from . import limits
from .atomic import write_files_atomically
from ..errors import InputError

__all__ = ["json_default", "finite_json", "dumps", "write_json", "read_json", "MAX_JSON_DEPTH"]

#: deepest accepted nesting of arrays / objects in a JSON file read by :func:`read_json`
MAX_JSON_DEPTH = 64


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


def _json_depth(text: str) -> int:
    """Deepest nesting of ``[`` / ``{`` outside strings (a cheap scan before ``json.loads``)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def read_json(path, missing: str = "file does not exist", *, allow_nan: bool = False):
    """The value of a strict JSON file; every problem as ``InputError(path, line, "json", …)``.

    Only a regular file within ``limits.MAX_BYTES["json"]`` is read (field ``file``
    otherwise, ``missing`` when it does not exist); NaN / Infinity, numbers longer than
    ``limits.MAX_NUMBER_CHARS`` characters and nesting deeper than :data:`MAX_JSON_DEPTH`
    are refused.  ``allow_nan``: read ``NaN`` / ``Infinity`` as floats (for a caller that checks
    every number of the schema itself and names the field).
    """
    path = os.fspath(path)
    data = limits.read_bounded(path, limits.MAX_BYTES["json"], missing)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(path, data[:e.start].count(b"\n") + 1, "json", "not UTF-8 text") from None

    def number(kind):
        def parse(tok):
            if len(tok) > limits.MAX_NUMBER_CHARS:
                raise ValueError(f"number of {len(tok)} characters (at most {limits.MAX_NUMBER_CHARS})")
            value = kind(tok)
            if kind is float and not math.isfinite(value) and not allow_nan:
                raise ValueError(f"{tok} is not a finite number")
            return value
        return parse

    def constant(name):
        if allow_nan:
            return float(name)
        raise ValueError(f"{name} is not valid JSON")

    if _json_depth(text) > MAX_JSON_DEPTH:
        raise InputError(path, None, "json", f"nested deeper than {MAX_JSON_DEPTH} levels")
    try:
        return json.loads(text, parse_int=number(int), parse_float=number(float), parse_constant=constant)
    except json.JSONDecodeError as e:
        raise InputError(path, e.lineno, "json", f"not valid JSON ({e.msg})") from None
    except (ValueError, RecursionError) as e:
        raise InputError(path, None, "json", f"not valid JSON ({e})") from None
