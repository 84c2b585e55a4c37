"""Shared geometry, the ground floor: rotations and their Jacobians, the batched rigid fit,
point-mesh distances and inside tests, plane/circle/line fits, prepared surfaces (topology, surfaces
and their compiled surface_kernels) and the argument checks they share (checks). Imports nothing of
articap."""
