"""Shared geometry, the ground floor: rotations and their Jacobians, the batched rigid fit,
point-mesh distances and inside tests, plane/circle/line fits. Imports nothing of articap."""
