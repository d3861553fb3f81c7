"""Measurement: image matching (NCC, least squares, targets) and point measurement in oriented photos."""
