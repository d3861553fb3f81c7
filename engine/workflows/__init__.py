"""Workflows: the chains of stages every front end (command line, add-on, sample pipeline,
benchmarks) calls, written once — :mod:`engine.workflows.orient` (resection, DLT, stepwise
stereo, SfM + georeferencing, bundle adjustment → one typed ``OrientationResult``)."""
