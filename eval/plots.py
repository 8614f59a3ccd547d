"""Pictures of an evaluation: poses drawn on the images, accuracy curves."""

from __future__ import annotations

import cv2
import numpy as np

from epose.core import drawing, geometry
from eval.detections import Detections
from eval.generator_view import Annotations

# BGR colours of the drawings.
GT_COLOR = (0, 200, 0)
PRED_COLOR = (255, 80, 0)
CLASS_COLORS = [(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180),
                (70, 240, 240), (240, 50, 230), (210, 245, 60), (0, 128, 128), (170, 110, 40),
                (128, 0, 0), (128, 128, 0), (0, 0, 128), (128, 128, 128)]


def _scaled(cube, scales, k):
    return cube if scales is None else cube * scales[k]


def draw_poses(image_rgb, camera_matrix, gt: Annotations, detections: Detections, cubes, names=None):
    """BGR image with ground-truth cubes (green) and predicted, scaled cubes (blue).

    Args:
        image_rgb: (H, W, 3) uint8 RGB. camera_matrix: (3, 3) K, pixels.
        gt: Annotations. detections: Detections (all kept, matched or not).
        cubes: {label: (8, 3) canonical-order corners in the model frame,
            dataset units}; each is scaled by the instance's or the
            prediction's per-axis scale where there is one.
        names: {label: name} for the detections' labels; None: the labels.
    Returns:
        (H, W, 3) uint8 BGR, ready for cv2.imwrite.
    """
    canvas = cv2.cvtColor(np.ascontiguousarray(image_rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
    for k, label in enumerate(gt.labels):
        if label in cubes:
            drawing.draw_posed_cube(canvas, _scaled(cubes[label], gt.scales, k),
                                    geometry.axis_angle_to_matrix(gt.axis_angle[k]), gt.translations[k],
                                    camera_matrix, GT_COLOR)
    for k, label in enumerate(detections.labels):
        if label not in cubes:
            continue
        drawing.draw_posed_cube(canvas, _scaled(cubes[label], detections.scalings, k),
                                geometry.axis_angle_to_matrix(detections.axis_angle[k]),
                                detections.translations[k], camera_matrix, PRED_COLOR)
        x1, y1 = detections.boxes[k, :2]
        text = f"{(names or {}).get(int(label), int(label))} {detections.scores[k]:.2f}"
        drawing.draw_label(canvas, text, (x1, y1 - 4), PRED_COLOR)
    return canvas


def _plot_panel(canvas, origin, size, xs, curves, title, x_label):
    """Draws one axes panel at ``origin`` (pixels) of ``size`` (width, height) with
    accuracy curves {name: ((T,) values in [0, 1], colour, thickness)} over ``xs`` (T,)."""
    x0, y0 = origin
    width, height = size
    left, bottom, top, right = 60, 45, 30, 15
    px0, py0, px1, py1 = x0 + left, y0 + top, x0 + width - right, y0 + height - bottom
    cv2.rectangle(canvas, (px0, py0), (px1, py1), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(canvas, title, (px0, y0 + 20), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    x_max = float(xs[-1]) if xs[-1] > 0 else 1.0
    for k in range(6):
        fraction = k / 5
        x = int(px0 + fraction * (px1 - px0))
        y = int(py1 - fraction * (py1 - py0))
        cv2.line(canvas, (x, py1), (x, py1 + 4), (0, 0, 0), 1)
        cv2.putText(canvas, f"{fraction * x_max:.3g}", (x - 12, py1 + 18), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.line(canvas, (px0 - 4, y), (px0, y), (0, 0, 0), 1)
        cv2.line(canvas, (px0, y), (px1, y), (225, 225, 225), 1)
        cv2.putText(canvas, f"{fraction:.1f}", (px0 - 32, y + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(canvas, x_label, (px0 + 60, py1 + 38), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for name, (values, color, thickness) in curves.items():
        points = np.stack([px0 + np.asarray(xs) / x_max * (px1 - px0),
                           py1 - np.clip(values, 0, 1) * (py1 - py0)], axis=1)
        cv2.polylines(canvas, [np.round(points).astype(np.int32)], False, color, thickness, cv2.LINE_AA)


def plot_accuracy_curves(result: dict, width=1100, height=480):
    """BGR uint8 image: ADD(-S) accuracy vs threshold (fraction of the diameter)
    and ADD-S accuracy vs distance (data units), overall (black) and per class."""
    canvas = np.full((height, width, 3), 255, dtype=np.uint8)
    legend_width = 180
    panel = ((width - legend_width) // 2, height)
    labels = [label for label in result["per_class"] if label in result["curves"]["ADD(-S)"]]
    for k, (kind, x_label) in enumerate((("ADD(-S)", "threshold / diameter"),
                                         ("ADD-S", "threshold (data units)"))):
        entry = result["curves"][kind]
        curves = {str(label): (entry[label], CLASS_COLORS[j % len(CLASS_COLORS)], 1)
                  for j, label in enumerate(labels)}
        if "overall" in entry:
            curves["overall"] = (entry["overall"], (0, 0, 0), 2)
        _plot_panel(canvas, (k * panel[0], 0), panel, entry["thresholds"], curves,
                    f"{kind} accuracy", x_label)
    font = cv2.FONT_HERSHEY_SIMPLEX
    x = 2 * panel[0] + 10
    rows = [("overall", (0, 0, 0))] + [(result["per_class"][label]["name"], CLASS_COLORS[j % len(CLASS_COLORS)])
                                       for j, label in enumerate(labels)]
    for j, (name, color) in enumerate(rows[: (height - 40) // 20]):
        y = 40 + 20 * j
        cv2.line(canvas, (x, y - 4), (x + 24, y - 4), color, 2)
        cv2.putText(canvas, str(name)[:18], (x + 30, y), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return canvas
