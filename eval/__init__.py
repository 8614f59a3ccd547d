"""Evaluation of 6D pose estimates: errors, matching, aggregation, evaluate() and a callback.

Pose errors (eval.metrics) are pure numpy; matching (eval.matching) and
aggregation (eval.aggregate) are apart from them; ``evaluate`` runs a
prediction model on a generator and reports every metric; ``EvaluateCallback``
calls it during training. The callback is imported lazily (it needs Keras).
"""

from eval.aggregate import ClassMatches, Thresholds, aggregate
from eval.evaluate import evaluate, format_summary, interpret_outputs, write_report
from eval.matching import ImageMatches, average_precision, box_iou, compute_ap, match_detections
from eval.metrics import (
    add,
    add_s,
    add_s_brute_force,
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    project_points,
    projection_error_2d,
    rotation_error,
    transform_points,
    translation_error,
)

__all__ = [
    "ClassMatches", "EvaluateCallback", "ImageMatches", "Thresholds", "add", "add_s",
    "add_s_brute_force", "aggregate", "average_precision", "axis_angle_to_matrix", "box_iou",
    "compute_ap", "evaluate", "format_summary", "interpret_outputs", "match_detections",
    "matrix_to_axis_angle", "project_points", "projection_error_2d", "rotation_error",
    "transform_points", "translation_error", "write_report",
]


def __getattr__(name):
    if name == "EvaluateCallback":
        from eval.callback import EvaluateCallback

        return EvaluateCallback
    raise AttributeError(f"module 'eval' has no attribute {name!r}")
