"""Workflows: the chains of engine stages that every front end (command line, add-on, sample
pipeline, benchmarks) calls, written once.

Modules are imported on use (this package imports nothing): :mod:`.orient` (resection, DLT,
stepwise stereo, SfM + georeferencing, bundle adjustment → one typed ``OrientationResult``),
:mod:`.photos` (image id → photo file, the one photo loader), :mod:`.surface` (dense → mesh →
UV → texture → export with named profiles) and :mod:`.inspect` (the geometry of the Inspect
views: rays, residual vectors, error ellipsoids, the coloured sparse cloud).
"""
