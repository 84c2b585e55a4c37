"""Text of results for the commands and the demos (numbers in, lines out)."""
from __future__ import annotations


def format_errors(e: dict) -> str:
    """One line of an object's errors against truth (articap.solvers.evaluation.object_errors's dict):
    'axis direction 0.009 deg, ..., translation 0.201 mm (1200 of 1200 frames valid)'; absent keys are left out."""
    keys = [("axis_direction_deg", "axis direction {:.3f} deg"), ("axis_distance_mm", "axis offset {:.3f} mm"),
            ("arti_mae_deg", "articulation {:.3f} deg"), ("vertex_mean_mm", "vertices {:.3f} mm"),
            ("rot_mean_deg", "rotation {:.3f} deg"), ("trans_mean_mm", "translation {:.3f} mm")]
    return ", ".join(f.format(e[k]) for k, f in keys if k in e) + f" ({e['valid']} of {e['frames']} frames valid)"
