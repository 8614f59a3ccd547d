"""Evaluation of 6D pose estimates: errors, matching, aggregation, evaluate() and a callback.

Pose errors (eval.metrics) are pure numpy; matching (eval.matching) and
aggregation (eval.aggregate) are apart from them. ``evaluate`` (eval.evaluate)
runs a prediction model on a generator, reading the model through
eval.detections and the generator through eval.generator_view, and reports
every metric (eval.report, eval.plots); ``EvaluateCallback`` calls it during
training. The callback is imported lazily (it needs Keras).
"""

from epose.core.geometry import axis_angle_to_matrix, matrix_to_axis_angle, project_points, transform_points
from eval.aggregate import ClassMatches, Thresholds, aggregate
from eval.detections import Detections, interpret_outputs, select_detections
from eval.evaluate import evaluate
from eval.matching import ImageMatches, average_precision, box_iou, compute_ap, match_detections
from eval.metrics import add, add_s, add_s_brute_force, projection_error_2d, rotation_error, translation_error
from eval.report import format_summary, write_report

__all__ = [
    "ClassMatches", "Detections", "EvaluateCallback", "ImageMatches", "Thresholds", "add", "add_s",
    "add_s_brute_force", "aggregate", "average_precision", "axis_angle_to_matrix", "box_iou",
    "compute_ap", "evaluate", "format_summary", "interpret_outputs", "match_detections",
    "matrix_to_axis_angle", "project_points", "projection_error_2d", "rotation_error",
    "select_detections", "transform_points", "translation_error", "write_report",
]


def __getattr__(name):
    if name == "EvaluateCallback":
        from eval.callback import EvaluateCallback

        return EvaluateCallback
    raise AttributeError(f"module 'eval' has no attribute {name!r}")
