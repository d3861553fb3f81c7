"""Synthetic ground truth for tests, benchmarks and the embedded samples' generators.

Modules (each imported on first use; ``import engine.synthetic`` loads none of them):

* :mod:`~engine.synthetic.scenes` — a textured height surface and exact photos of it (the
  ray-marching renderer used by the dense, mesh, texture and ortho tests);
* :mod:`~engine.synthetic.blocks` — aerial and close-range bundle blocks with known truth;
* :mod:`~engine.synthetic.tombstone_targets` — the embedded tombstone sample (targets, truth
  cameras, the project), written by ``blend_samples/make_sample_project.py``;
* :mod:`~engine.synthetic.relief_sample` — the embedded relief sample's slab, targets and truth
  cameras, rendered by ``blend_samples/generate_sample.py``;
* :mod:`~engine.synthetic.relief_scene` — the relief slab of the surface tests at UTM-sized
  coordinates, photographed exactly by 4 small cameras (tests of the surface workflow and of
  the add-on's Surface section);
* :mod:`~engine.synthetic.object_scene` — a small monument on a dark background, photographed
  unlit by 16 photos from two rings, with its true mesh and albedo bounds, and the measures of
  a reconstruction against it (the acceptance scene of issue 15, tests/test_surface_object.py);
* :mod:`~engine.synthetic.mesh_distance` — distance of points to a (true) triangle mesh;
* :mod:`~engine.synthetic.compare` — generated files against committed ones, number by number
  within stated tolerances (never float text).

The scene names (``look_at``, ``render``, ``relief_surface``, …) are also reachable here,
``from engine.synthetic import look_at``, as before the package existed.

Layering (docs/architecture.md): this package may use the core, ``geometry`` and the stage
packages; nothing in the engine imports it — only tests, benchmarks and the sample scripts.
"""
from __future__ import annotations

import importlib

#: names re-exported from :mod:`engine.synthetic.scenes`
_SCENE_NAMES = ("HeightSurface", "noise_texture", "relief_surface", "terrain_surface", "look_at",
                "render", "RenderResult", "synthetic_project")

__all__ = list(_SCENE_NAMES)


def __getattr__(name: str):
    if name not in _SCENE_NAMES:
        raise AttributeError(f"module 'engine.synthetic' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.scenes"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
