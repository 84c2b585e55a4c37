"""Per-frame maths: rigid pose, articulation, LBS hand/body models, marker fitting, contact."""
