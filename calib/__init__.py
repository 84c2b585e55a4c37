"""Rotation-axis calibration of an articulated object from a calibration capture: circle fits of the moving
markers in the base frame, then a joint refinement of the axis (`axis`, `refine`)."""
