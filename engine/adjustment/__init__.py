"""Adjustment: the bundle block adjustment, its initial values, BAL problems, calibration, independent-model blocks."""
