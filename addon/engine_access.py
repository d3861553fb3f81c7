"""Make the pure-Python engine importable from inside Blender (no bpy import here).

Two layouts:

* **developer mode** — the add-on package ``addon`` sits next to ``engine`` in the
  repository and the repository root is on ``sys.path`` (tests, ``--python`` scripts, the
  editable install): ``import engine`` already works and nothing is changed;
* **installed extension** — ``tools/build_addon.py`` vendors the engine *inside* the
  extension (``<extension>/engine/``); the extension folder is appended to ``sys.path`` so
  that the engine is the same top-level package ``engine`` in both layouts (its modules use
  relative imports, and one package name means one copy of every class, e.g.
  ``engine.errors.Cancelled``).

``engine/geometry/blender_frame.py`` identifies *our* engine, not some unrelated package named engine.
"""
from __future__ import annotations

import importlib.util
import os
import sys

__all__ = ["ensure_engine"]


def ensure_engine() -> None:
    """Add the folder holding ``engine`` to ``sys.path`` if ``import engine`` would fail."""
    if "engine" in sys.modules or importlib.util.find_spec("engine") is not None:
        return
    here = os.path.dirname(os.path.realpath(__file__))
    for root in (here, os.path.dirname(here)):
        # blender_frame.py identifies *our* engine, not some unrelated package named engine
        if os.path.isfile(os.path.join(root, "engine", "geometry", "blender_frame.py")):
            if root not in sys.path:
                sys.path.append(root)
            return
