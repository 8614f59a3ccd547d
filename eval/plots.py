"""Pictures of an evaluation: poses drawn on the images, and charts drawn with matplotlib.

Poses are drawn with OpenCV (``epose.core.drawing``) on the images
themselves. The charts (accuracy against threshold, learning curves, bar
charts of benchmark figures) are matplotlib figures rendered by its Agg
canvas: no pyplot, so no global backend is chosen or changed for a program
that imports this module, and no display is needed.
"""

from __future__ import annotations

import io
import pathlib

import cv2
import numpy as np

from epose.core import drawing, geometry
from epose.core.files import write_atomically
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD
from eval.detections import Detections, filtered_model, interpret_outputs, predict, select_detections
from eval.generator_view import Annotations, GeneratorView

# BGR colours of the drawn poses (the charts use matplotlib's colour cycle).
GT_COLOR = (0, 200, 0)
PRED_COLOR = (255, 80, 0)
# Pixels per inch of the charts: a figure of W x H inches is 100 W x 100 H pixels.
DPI = 100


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


def draw_examples(prediction_model, generator, indices, score_threshold=EVALUATION_SCORE_THRESHOLD,
                  max_side=None) -> list:
    """Images of a generator with their true and predicted cubes (``draw_poses``), e.g. for TensorBoard.

    Each image shows its ground truth and the model's best detections above
    ``score_threshold``, as many as the image has objects (at least one), so
    that an untrained model's many low scores do not hide the picture.

    Args:
        prediction_model: as ``eval.evaluate.evaluate`` takes it.
        generator: evaluation dataset with the original generator methods.
        indices: image indices of the generator.
        score_threshold: float. Detections with a score above it may be drawn.
        max_side: int or None. Larger images are shrunk to this many pixels
            on their longer side (after drawing); None: original size.
    Returns:
        list of (H, W, 3) uint8 BGR images, one per index.
    """
    model = filtered_model(prediction_model, score_threshold)
    view = GeneratorView(generator, model)
    pictures = []
    for index in indices:
        raw_image = np.asarray(generator.load_image(index))
        camera_matrix = np.asarray(generator.load_camera_matrix(index), dtype=np.float64)
        gt = view.annotations(generator.load_annotations(index), index)
        image, scale = view.preprocess(raw_image)
        outputs = interpret_outputs(predict(model, image, view.camera_input(camera_matrix, scale)))
        detections = view.detections(select_detections(outputs, scale, score_threshold,
                                                       max_detections=max(1, len(gt.labels))))
        picture = draw_poses(raw_image, camera_matrix, gt, detections, view.cubes, view.names)
        side = max(picture.shape[:2])
        if max_side is not None and side > max_side:
            factor = max_side / side
            size = (max(1, round(picture.shape[1] * factor)), max(1, round(picture.shape[0] * factor)))
            picture = cv2.resize(picture, size, interpolation=cv2.INTER_AREA)
        pictures.append(picture)
    return pictures


# === Charts ===


def _figure(width, height):
    """A matplotlib Figure of ``width`` x ``height`` pixels on its own Agg canvas."""
    # Imported here: matplotlib takes about half a second to import, and most
    # users of eval (metrics, evaluate() without a plot) never draw a chart.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width / DPI, height / DPI), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _bgr(figure) -> np.ndarray:
    """The rendered figure as an (H, W, 3) uint8 BGR image."""
    figure.canvas.draw()
    return cv2.cvtColor(np.asarray(figure.canvas.buffer_rgba()), cv2.COLOR_RGBA2BGR)


def _save_png(figure, path) -> pathlib.Path:
    """Writes the figure as a PNG file (atomically); returns the path."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI)
    return write_atomically(path, buffer.getvalue())


def _points(name, points) -> np.ndarray:
    """(N, 2) float array of a curve's [[x, y], ...]; raises ValueError naming the curve."""
    array = np.asarray(points, dtype=np.float64)
    if array.size == 0:
        return np.zeros((0, 2))
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"curve {name!r} must be a list of [step, value] pairs, got an array of shape {array.shape}.")
    return array


def plot_accuracy_curves(result: dict, width=1100, height=480) -> np.ndarray:
    """ADD(-S) accuracy against threshold (fraction of the diameter) and ADD-S accuracy
    against distance (data units), overall (black) and per class.

    Args:
        result: an ``eval.evaluate.evaluate`` result (its "curves" and "per_class").
        width, height: int. Pixels of the image.
    Returns:
        (height, width, 3) uint8 BGR image, ready for cv2.imwrite.
    """
    figure = _figure(width, height)
    labels = [label for label in result["per_class"] if label in result["curves"]["ADD(-S)"]]
    axes = figure.subplots(1, 2, sharey=True)
    for axis, (kind, x_label) in zip(axes, (("ADD(-S)", "threshold / diameter"),
                                            ("ADD-S", "threshold (data units)"))):
        entry = result["curves"][kind]
        xs = np.asarray(entry["thresholds"], dtype=np.float64)
        for j, label in enumerate(labels):
            axis.plot(xs, entry[label], color=f"C{j % 10}", linewidth=1.2,
                      label=str(result["per_class"][label]["name"]))
        if "overall" in entry:
            axis.plot(xs, entry["overall"], color="black", linewidth=2.2, label="overall")
        axis.set_xlim(0.0, float(xs[-1]) if xs.size and xs[-1] > 0 else 1.0)
        axis.set_ylim(-0.02, 1.02)  # lines at 0 and 1 stay visible
        axis.set_xlabel(x_label)
        axis.set_title(f"{kind} accuracy")
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy")
    handles, names = axes[0].get_legend_handles_labels()
    if handles:
        figure.legend(handles, names, loc="outside right upper", fontsize="small")
    return _bgr(figure)


def plot_learning_curves(curves: dict, path, title="Learning curves", x_label="training steps",
                         y_label="held-out ADD(-S)", y_limits=(0.0, 1.0), width=700, height=400,
                         y_log=False) -> pathlib.Path:
    """Writes a PNG of one line per variant: a metric against training steps.

    Args:
        curves: {variant name: [[step, value], ...]}; a variant without
            points is left out of the chart. NaN values leave a gap.
        path: the PNG file (written atomically).
        title, x_label, y_label: str. y_limits: (low, high) or None (automatic).
        width, height: int. Pixels of the image.
        y_log: bool. A logarithmic value axis (values must then be positive).
    Returns:
        pathlib.Path of the file. Raises ValueError for a curve that is not
        a list of [step, value] pairs, or with ``y_log`` has a value <= 0.
    """
    figure = _figure(width, height)
    axis = figure.subplots()
    for name, points in curves.items():
        array = _points(name, points)
        if len(array):
            if y_log and np.any(array[:, 1] <= 0):
                raise ValueError(f"curve {name!r} has values <= 0, which a logarithmic axis cannot show.")
            axis.plot(array[:, 0], array[:, 1], marker=".", label=str(name))
    if y_log:
        axis.set_yscale("log")
    axis.set_xlabel(x_label)
    axis.set_ylabel(y_label)
    if y_limits is not None:
        axis.set_ylim(*y_limits)
    axis.set_title(title)
    axis.grid(alpha=0.3)
    if axis.get_legend_handles_labels()[0]:
        axis.legend()
    return _save_png(figure, path)


def plot_bars(values: dict, path, title, unit, baseline=None, width=700, height=None) -> pathlib.Path:
    """Writes a PNG bar chart of benchmark figures (one horizontal bar per entry, in order).

    Args:
        values: {name: float}, e.g. median milliseconds per graph.
        path: the PNG file (written atomically).
        title: str. unit: str written after each value (e.g. "ms").
        baseline: a key of ``values`` or None; each bar is then labelled
            with its ratio to it as well (the baseline is drawn grey).
        width: int. height: int or None (60 pixels plus 32 per bar).
    Returns:
        pathlib.Path of the file. Raises ValueError for no values or an
        unknown baseline.
    """
    if not values:
        raise ValueError("plot_bars needs at least one value, got none.")
    if baseline is not None and baseline not in values:
        raise ValueError(f"baseline {baseline!r} is not one of the values {list(values)}.")
    names = [str(name) for name in values]
    numbers = np.asarray([float(value) for value in values.values()])
    figure = _figure(width, height or 60 + 32 * len(names))
    axis = figure.subplots()
    colors = ["0.6" if name == baseline else "C0" for name in values]
    positions = np.arange(len(names))
    axis.barh(positions, numbers, color=colors)
    axis.set_yticks(positions, names)
    axis.invert_yaxis()  # the first entry on top, as in a table
    reference = float(values[baseline]) if baseline is not None else None
    for position, number in zip(positions, numbers):
        text = f" {number:.3g} {unit}"
        if reference:
            text += f" ({number / reference:.2f}x)"
        axis.text(number, position, text, va="center", fontsize="small")
    axis.set_xlim(0.0, max(float(np.nanmax(numbers)), 1e-12) * 1.35)
    axis.set_xlabel(unit)
    axis.set_title(title)
    axis.grid(axis="x", alpha=0.3)
    return _save_png(figure, path)
