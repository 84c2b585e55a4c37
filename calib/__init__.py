"""Rotation-axis calibration of articulated objects from a calibration capture."""
