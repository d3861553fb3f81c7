"""Distance of points to a triangle mesh, for measuring a reconstruction against a known surface.

``blend_samples/pipeline.py`` measures the reconstructed mesh against the true surface of the
synthetic sample (:mod:`engine.synthetic.relief_sample`) or a ``reference_mesh.ply``, and
``blend_samples/generate_sample.py`` the decimation error of that reference mesh.

The implementation is the engine's own (:func:`engine.surface.quality.point_mesh_distance`,
used by the mesh quality numbers); this module re-exports it for the scripts.
"""
from __future__ import annotations

from ..surface.quality import point_mesh_distance

__all__ = ["point_mesh_distance"]
