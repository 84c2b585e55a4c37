"""Per-frame maths on arrays: rigid pose and articulation of objects, LBS hand models (the open hand, MANO
files), marker layouts on hands, marker fitting (stage I shape and offsets, stage II tracking), evaluation
against ground truth. Reads no files of the project's own; takes dataclasses and arrays."""
