"""The add-on's engine, imported under the add-on's own package name (no bpy import here).

The add-on imports the engine as its subpackage ``<addon>.engine`` (``from .engine.geometry
import camera``), never as a global top-level ``engine``, so another add-on that ships a package
named ``engine`` cannot collide with it.  Two layouts:

* **installed extension** — ``tools/build_addon.py`` vendors the engine *inside* the extension
  (``<extension>/engine/``): ``bl_ext.<repo>.photogrammetry_lab.engine`` is a real subpackage
  and nothing is put on ``sys.path``;
* **developer mode** — the add-on package ``addon`` sits next to ``engine`` in the repository
  (tests, ``--python`` scripts, the editable install): :func:`install` registers an import
  alias so that ``addon.engine`` and every ``addon.engine.<module>`` *are* the modules
  ``engine`` and ``engine.<module>`` (one copy of every class, so ``engine.errors.InputError``
  raised by the engine is the class the add-on catches, and tests may use either name).

``engine/geometry/blender_frame.py`` identifies *our* engine, not some unrelated package named
engine.
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import os
import sys

__all__ = ["install", "vendored"]

_MARKER = os.path.join("engine", "geometry", "blender_frame.py")


def vendored(addon_dir: str) -> bool:
    """True when the engine is vendored inside the add-on folder (installed extension)."""
    return os.path.isfile(os.path.join(addon_dir, _MARKER))


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finder + loader mapping ``<alias>[.x.y]`` to the already importable ``<target>[.x.y]``."""

    def __init__(self, alias: str, target: str):
        self.alias, self.target = alias, target

    def _real(self, fullname: str) -> str | None:
        if fullname == self.alias or fullname.startswith(self.alias + "."):
            return self.target + fullname[len(self.alias):]
        return None

    def find_spec(self, fullname, path=None, target=None):
        real = self._real(fullname)
        if real is None:
            return None
        spec = importlib.util.find_spec(real)
        if spec is None:
            return None
        return importlib.util.spec_from_loader(fullname, self,
                                               is_package=spec.submodule_search_locations is not None)

    def create_module(self, spec):
        # the real module object itself: its __name__ and __spec__ stay those of ``engine.…``
        return importlib.import_module(self._real(spec.name))

    def exec_module(self, module):
        pass  # already executed under its real name


def install(package: str, addon_dir: str) -> None:
    """Make ``<package>.engine`` importable (see the module docstring); idempotent.

    Raises ImportError with a clear message when neither a vendored engine nor the repository's
    ``engine`` package can be found.
    """
    if vendored(addon_dir):
        return
    alias = f"{package}.engine"
    if any(isinstance(f, _Alias) and f.alias == alias for f in sys.meta_path):
        return
    spec = importlib.util.find_spec("engine")
    origin = getattr(spec, "origin", None) if spec is not None else None
    root = os.path.dirname(os.path.dirname(origin)) if origin else None
    if root is None or not os.path.isfile(os.path.join(root, _MARKER)):
        raise ImportError("Photogrammetry Lab: the engine is missing (not vendored in the add-on and the "
                          "repository's 'engine' package is not importable); build the extension with "
                          "'make addon' or put the repository on Python's path")
    sys.meta_path.insert(0, _Alias(alias, "engine"))

