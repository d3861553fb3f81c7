"""The origin side-car: one JSON file per model file stating exactly the origin of that file.

Every model file written by the engine (:mod:`engine.io.mesh_export`: OBJ, GLB, PLY) and by the
Blender add-on (``pglab.export_model``) gets a side-car ``<model file>.json`` (e.g.
``model.obj.json``, ``model.glb.json``) written by :func:`write_origin_sidecar` /
:func:`origin_sidecar_files`, and read back by :func:`read_origin_sidecar`.  The side-car
describes *that* file only (its companions MTL / PNG included), so files of one export shifted
differently (a float32 glTF shifted to a round origin next to an OBJ in world coordinates) each
state their own origin.

Schema (version 1)
------------------
::

    {
      "schema": "pglab.origin",          # identifies the file
      "version": 1,
      "file": "model.obj",               # the model file described (name, same folder)
      "files": ["model.mtl", "model.obj", "model.png"],   # every file it covers
      "origin": [X, Y, Z],               # float64, world units; [0, 0, 0] for world coordinates
      "world_coordinates": false,        # true: the file holds world coordinates (origin 0)
      "axes": "world",                   # "world" or "gltf_y_up" (below)
      "world_from_file": "(X, Y, Z) = (x, y, z) + origin",   # the rule, in words
      "units": "m",
      ...                                # free extra fields of the writer (add-on: objects, faces, ...)
    }

The rule: ``world = A · file + origin`` with ``A`` given by ``axes``

* ``world``: file axes = world axes (Z up), ``(X, Y, Z) = (x, y, z) + origin``;
* ``gltf_y_up``: the glTF Y-up convention, file ``(x, y, z) = (X', Z', −Y')`` with
  ``(X', Y', Z') = world − origin``, i.e. ``(X, Y, Z) = (x, −z, y) + origin``.

:meth:`OriginSidecar.world_from_file` applies it.  Extra fields are stored at the top level
beside the schema keys (they may not reuse a schema key) and come back in
:attr:`OriginSidecar.extra`.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ..errors import InputError
from . import limits
from .atomic import write_files_atomically
from .jsonio import read_json

__all__ = ["Axes", "OriginSidecar", "SCHEMA", "VERSION", "sidecar_path", "origin_sidecar_files",
           "write_origin_sidecar", "read_origin_sidecar", "finite_origin"]

#: value of the ``"schema"`` key
SCHEMA = "pglab.origin"
#: the schema version written (readers accept this version and older)
VERSION = 1
#: appended to the model file name: ``model.obj`` → ``model.obj.json``
SUFFIX = ".json"


class Axes(StrEnum):
    """Axes of the coordinates in a model file (module docstring, "The rule")."""

    WORLD = "world"          #: file axes = world axes (Z up)
    GLTF_Y_UP = "gltf_y_up"  #: glTF Y-up: file (x, y, z) = world (X, Z, −Y) (after the origin shift)


#: ``world_from_file`` rotation A (world = A · file + origin) of each axes convention
_WORLD_FROM_FILE = {
    Axes.WORLD: np.eye(3),
    Axes.GLTF_Y_UP: np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
}
_RULE = {
    Axes.WORLD: "(X, Y, Z) = (x, y, z) + origin",
    Axes.GLTF_Y_UP: "(X, Y, Z) = (x, -z, y) + origin (glTF Y-up: file (x, y, z) = (X', Z', -Y'), "
                    "(X', Y', Z') = world - origin)",
}
_KEYS = ("schema", "version", "file", "files", "origin", "world_coordinates", "axes", "world_from_file", "units")


def finite_origin(origin, source: str = "<origin>", field: str = "origin") -> np.ndarray:
    """``origin`` as a finite (3,) float64 array; :class:`InputError` (``source``, ``field``) otherwise."""
    try:
        o = np.asarray(origin, float).reshape(-1)
    except (TypeError, ValueError):
        o = np.zeros(0)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise InputError(source, None, field, f"{origin!r}: expected three finite numbers")
    return o


@dataclass(eq=False)
class OriginSidecar:
    """The content of one origin side-car (module docstring).

    Attributes
    ----------
    file : str
        Name of the model file described (no folder: the side-car sits beside it).
    origin : (3,) float64
        ``world = A · file + origin`` [units]; zeros when the file holds world coordinates.
    files : list of str
        Every file the side-car covers (the model file and its companions, e.g. MTL and PNG).
    axes : Axes
        Axes convention of the file coordinates.
    units : str
        Length unit of the file and the origin.
    extra : dict
        The writer's free extra fields (JSON-serialisable).
    """

    file: str
    origin: np.ndarray
    files: list = field(default_factory=list)
    axes: Axes = Axes.WORLD
    units: str = "m"
    extra: dict = field(default_factory=dict)

    @property
    def world_coordinates(self) -> bool:
        """True when the file holds world coordinates (origin zero, world axes)."""
        return bool(np.all(self.origin == 0.0)) and self.axes == Axes.WORLD

    def world_from_file(self, points) -> np.ndarray:
        """World coordinates ``(N, 3)`` of file coordinates ``(N, 3)``."""
        P = np.asarray(points, float).reshape(-1, 3)
        return P @ _WORLD_FROM_FILE[self.axes].T + self.origin

    def file_from_world(self, points) -> np.ndarray:
        """File coordinates ``(N, 3)`` of world coordinates ``(N, 3)``."""
        X = np.asarray(points, float).reshape(-1, 3)
        return (X - self.origin) @ _WORLD_FROM_FILE[self.axes]

    def __eq__(self, other) -> bool:
        return isinstance(other, OriginSidecar) and self.to_dict() == other.to_dict()

    def to_dict(self) -> dict:
        d = {"schema": SCHEMA, "version": VERSION, "file": self.file, "files": sorted(self.files),
             "origin": [float(v) for v in self.origin], "world_coordinates": self.world_coordinates,
             "axes": str(self.axes), "world_from_file": _RULE[self.axes], "units": self.units}
        clash = sorted(set(self.extra) & set(_KEYS))
        if clash:
            raise InputError("<origin side-car>", None, clash[0], "an extra field may not reuse a schema key")
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, d, source: str = "<origin side-car>") -> "OriginSidecar":
        """Check and read a side-car dictionary; ``source`` names it in errors."""
        def fail(key, problem):
            return InputError(source, None, key, problem)
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            raise fail("schema", f"not an origin side-car (expected \"schema\": \"{SCHEMA}\")")
        v = d.get("version")
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= VERSION:
            raise fail("version", f"{v!r}: this reader knows versions 1 to {VERSION}")
        for key in _KEYS:
            if key not in d:
                raise fail(key, "missing")
        if not isinstance(d["file"], str) or not d["file"]:
            raise fail("file", f"{d['file']!r}: expected a file name")
        if not isinstance(d["files"], list) or not all(isinstance(f, str) for f in d["files"]):
            raise fail("files", "expected a list of file names")
        o = finite_origin(d["origin"], source)
        if not np.all(np.abs(o) <= limits.MAX_COORDINATE):
            raise fail("origin", f"{o.tolist()}: beyond ±{limits.MAX_COORDINATE:g}")
        try:
            axes = Axes(d["axes"])
        except ValueError:
            raise fail("axes", f"{d['axes']!r}: expected one of {', '.join(Axes)}") from None
        if not isinstance(d["units"], str):
            raise fail("units", f"{d['units']!r}: expected a unit name")
        out = cls(file=d["file"], origin=o, files=list(d["files"]), axes=axes, units=d["units"],
                  extra={k: val for k, val in d.items() if k not in _KEYS})
        if bool(d["world_coordinates"]) != out.world_coordinates:
            raise fail("world_coordinates", f"{d['world_coordinates']!r} contradicts origin {o.tolist()} "
                       f"and axes {axes}")
        return out


def sidecar_path(model_path) -> str:
    """The side-car of a model file: ``model.obj`` → ``model.obj.json``."""
    return os.fspath(model_path) + SUFFIX


def _sidecar(model_path, origin, files, axes, units, extra) -> OriginSidecar:
    name = os.path.basename(os.fspath(model_path))
    o = np.zeros(3) if origin is None else finite_origin(origin, "<origin side-car>")
    names = sorted({name, *(os.path.basename(os.fspath(f)) for f in (files or ()))})
    return OriginSidecar(file=name, origin=o, files=names, axes=Axes(axes), units=units, extra=dict(extra or {}))


def _text(sc: OriginSidecar) -> str:
    return json.dumps(sc.to_dict(), indent=2, allow_nan=False) + "\n"


def origin_sidecar_files(model_path, origin, *, files=None, axes: Axes = Axes.WORLD, units: str = "m",
                         extra: dict | None = None) -> dict:
    """``{side-car path: JSON text}`` of ``model_path`` for :func:`engine.io.atomic.write_files_atomically`.

    Parameters
    ----------
    model_path : str or os.PathLike
        The model file described.
    origin : (3,) or None
        ``world = A · file + origin``; None (or zeros) = the file holds world coordinates.
    files : iterable of paths, optional
        The companions covered (MTL, textures); the model file is always included.
    axes : Axes
    units : str
    extra : dict, optional
        Free extra fields (may not reuse a schema key).
    """
    return {sidecar_path(model_path): _text(_sidecar(model_path, origin, files, axes, units, extra))}


def write_origin_sidecar(model_path, origin, *, files=None, axes: Axes = Axes.WORLD, units: str = "m",
                         extra: dict | None = None) -> OriginSidecar:
    """Write the side-car of ``model_path`` (atomically; arguments of :func:`origin_sidecar_files`)
    to :func:`sidecar_path` and return what was written."""
    sc = _sidecar(model_path, origin, files, axes, units, extra)
    write_files_atomically({sidecar_path(model_path): _text(sc)})
    return sc


def read_origin_sidecar(path) -> OriginSidecar:
    """Read a side-car: ``path`` is the side-car itself or the model file it describes."""
    path = os.fspath(path)
    if not path.endswith(SUFFIX):
        path = sidecar_path(path)
    return OriginSidecar.from_dict(read_json(path, "origin side-car not found", allow_nan=True), path)
