"""Geometry: rotations, the camera model, collinearity, corrections, 2D/3D transforms, n-ray intersection, the Blender frame."""
