"""Orientation: interior (fiducials), DLT, space resection, relative and absolute orientation, model formation, epipolar images."""
