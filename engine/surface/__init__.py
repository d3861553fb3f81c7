"""Surfaces: dense matching, DSM/DTM, meshes, UV atlas and texture baking."""
