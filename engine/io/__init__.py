"""File input/output of the engine (no bpy): one module per format (``engine.io.project_csv``
for the project folder, ``engine.io.ply``, ``engine.io.raster`` …); import them directly."""
