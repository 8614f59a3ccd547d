"""Tests of eval.plots: the matplotlib charts (read back as PNG files) and the drawn examples,
also as the evaluation callback writes them to TensorBoard."""

import os
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest

from eval.aggregate import ClassMatches, aggregate
from eval.callback import EvaluateCallback
from eval.plots import (GT_COLOR, PRED_COLOR, draw_examples, plot_accuracy_curves, plot_bars,
                        plot_learning_curves)

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# matplotlib's first colours ("C0", "C1") and grey "0.6", as BGR.
C0_BGR, C1_BGR, GREY_BGR = (180, 119, 31), (14, 127, 255), (153, 153, 153)


def _read_png(path, shape):
    """The file as a BGR image, checked to be a PNG of ``shape`` (H, W, 3) with a drawing on it."""
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    image = cv2.imread(str(path))
    assert image is not None and image.shape == shape and image.dtype == np.uint8
    _assert_drawn(image)
    return image


def _assert_drawn(image):
    """A chart, not a blank or noisy canvas: mostly white, with some dark ink (text, axes) and many shades."""
    white = np.all(image >= 250, axis=2).mean()
    dark = np.all(image <= 60, axis=2).mean()
    assert 0.5 < white < 0.99, white
    assert dark > 0.001, dark
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 20


def _pixels_of(image, bgr, tolerance=12):
    return int(np.count_nonzero(np.all(np.abs(image.astype(int) - bgr) <= tolerance, axis=2)))


def _result():
    """An evaluate()-style result of two classes (ape: 2 annotations, 1 matched; cat: 1, matched)."""
    matches = {
        0: ClassMatches(2, scores=[0.9, 0.2], true_positives=[True, False], add=[5.0], add_s=[4.0],
                        rotation_error=[2.0], translation_error=[3.0], projection_error=[1.0]),
        1: ClassMatches(1, scores=[0.8], true_positives=[True], add=[10.0], add_s=[8.0],
                        rotation_error=[10.0], translation_error=[25.0], projection_error=[6.0]),
    }
    return aggregate(matches, {0: 100.0, 1: 150.0}, {0: False, 1: False}, names={0: "ape", 1: "cat"})


def test_accuracy_curves_are_a_chart_of_the_requested_size_with_a_line_per_class(tmp_path):
    image = plot_accuracy_curves(_result())
    assert image.shape == (480, 1100, 3) and image.dtype == np.uint8
    path = tmp_path / "curves.png"
    assert cv2.imwrite(str(path), image)  # as evaluate(plot_path=...) writes it
    image = _read_png(path, (480, 1100, 3))
    # One line per class in both panels, in matplotlib's first two colours.
    left, right = image[:, :520], image[:, 520:]
    for panel in (left, right):
        assert _pixels_of(panel, C0_BGR) > 50 and _pixels_of(panel, C1_BGR) > 50
    assert plot_accuracy_curves(_result(), width=640, height=320).shape == (320, 640, 3)


def test_learning_curves_png_has_a_line_per_variant(tmp_path):
    curves = {"base": [[40, 0.0], [80, 0.1], [120, 0.35], [160, 0.5]],
              "cube": [[40, 0.05], [80, 0.2], [120, float("nan")], [160, 0.6]],
              "empty": []}
    path = plot_learning_curves(curves, tmp_path / "learning.png", title="Learning from scratch")
    assert path == tmp_path / "learning.png"
    image = _read_png(path, (400, 700, 3))
    assert _pixels_of(image, C0_BGR) > 100 and _pixels_of(image, C1_BGR) > 100
    # A chart of another size, with the y axis left free.
    image = _read_png(plot_learning_curves({"base": [[1, 3.0], [2, 5.0]]}, tmp_path / "small.png",
                                           y_label="loss", y_limits=None, width=320, height=240),
                      (240, 320, 3))
    assert not list(tmp_path.glob("*.tmp*"))
    with pytest.raises(ValueError, match=r"curve 'bad' must be a list of \[step, value\] pairs"):
        plot_learning_curves({"bad": [1, 2, 3]}, tmp_path / "bad.png")


def _row_of(image, bgr):
    """The median row of a colour's pixels: a line's, which outnumber those of its legend entry."""
    rows, _ = np.nonzero(np.all(np.abs(image.astype(int) - bgr) <= 12, axis=2))
    return float(np.median(rows))


def test_a_logarithmic_axis_tells_apart_values_orders_of_magnitude_below_the_largest(tmp_path):
    # 1e-5 and 1e-4 under a largest value of 1: on a linear axis both lines lie on the floor.
    curves = {"collapsed": [[1, 1e-5], [2, 1e-5]], "less": [[1, 1e-4], [2, 1e-4]], "true": [[1, 1.0], [2, 1.0]]}
    log = _read_png(plot_learning_curves(curves, tmp_path / "log.png", y_limits=None, y_log=True), (400, 700, 3))
    linear = _read_png(plot_learning_curves(curves, tmp_path / "linear.png", y_limits=None), (400, 700, 3))
    assert _row_of(log, C0_BGR) - _row_of(log, C1_BGR) > 50
    # On the linear axis the second line covers the first: little of the first shows but its legend entry.
    assert _pixels_of(linear, C0_BGR) < _pixels_of(log, C0_BGR) / 3
    with pytest.raises(ValueError, match="curve 'zero' has values <= 0, which a logarithmic axis cannot show"):
        plot_learning_curves({"zero": [[1, 0.0], [2, 0.5]]}, tmp_path / "zero.png", y_limits=None, y_log=True)


def test_bar_chart_of_benchmark_figures(tmp_path):
    values = {"EfficientNetB0": 78.0, "EfficientPose phi 0": 125.0, "ONNX Runtime": 35.0}
    path = plot_bars(values, tmp_path / "latency.png", title="Latency, batch 1", unit="ms",
                     baseline="EfficientNetB0")
    image = _read_png(path, (60 + 32 * 3, 700, 3))
    assert _pixels_of(image, GREY_BGR, tolerance=3) > 300  # the baseline's bar
    assert _pixels_of(image, C0_BGR, tolerance=3) > 600  # the two others
    with pytest.raises(ValueError, match="baseline 'GPU' is not one of the values"):
        plot_bars(values, tmp_path / "x.png", title="t", unit="ms", baseline="GPU")
    with pytest.raises(ValueError, match="at least one value"):
        plot_bars({}, tmp_path / "x.png", title="t", unit="ms")


def test_charts_leave_pyplot_and_the_backend_alone(tmp_path):
    """Drawing a chart imports no pyplot, so a program's own matplotlib backend is untouched."""
    script = textwrap.dedent(f"""
        import sys
        import matplotlib
        backend = matplotlib.get_backend()
        from eval.plots import plot_learning_curves
        plot_learning_curves({{"a": [[0, 0.1], [1, 0.2]]}}, {str(tmp_path / "a.png")!r})
        assert "matplotlib.pyplot" not in sys.modules, "pyplot imported"
        assert matplotlib.get_backend() == backend, (backend, matplotlib.get_backend())
    """)
    completed = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                               env=dict(os.environ, MPLBACKEND="svg"), timeout=120)
    assert completed.returncode == 0, completed.stderr
    assert cv2.imread(str(tmp_path / "a.png")).shape == (400, 700, 3)


# === Drawn examples ===

K = np.array([[500.0, 0.0, 80.0], [0.0, 500.0, 60.0], [0.0, 0.0, 1.0]])
CUBE = np.array([[x, y, z] for z in (-25.0, 25.0) for x, y in ((-25, -25), (25, -25), (25, 25), (-25, 25))])


class OneCubeGenerator:
    """Two 160 x 120 grey images, each with one 50 mm cube 500 mm in front of the camera, centred."""

    def size(self):
        return 2

    def num_classes(self):
        return 1

    def load_image(self, index):
        return np.full((120, 160, 3), 90, dtype=np.uint8)

    def load_annotations(self, index):
        return {"labels": np.array([0]), "bboxes": np.array([[55.0, 35.0, 105.0, 85.0]]),
                "rotations": np.zeros((1, 3)), "translations": np.array([[0.0, 0.0, 500.0]])}

    def load_camera_matrix(self, index):
        return K.copy()

    def get_bbox_3d_dict(self):
        return {0: CUBE}

    def preprocess_image(self, image):
        return image.astype(np.float32) / 255.0, 1.0


class TwoDetections:
    """A prediction model (plain callable) with the best detection on the cube's right, a weaker one on its left."""

    def __call__(self, inputs):
        boxes = np.array([[[70.0, 35.0, 120.0, 85.0], [10.0, 35.0, 60.0, 85.0]]], np.float32)
        return [boxes, np.array([[0.9, 0.6]], np.float32), np.zeros((1, 2), np.int32),
                np.zeros((1, 2, 3), np.float32), np.array([[[30.0, 0.0, 500.0], [-60.0, 0.0, 500.0]]], np.float32)]


def test_draw_examples_draws_truth_and_the_best_detections(tmp_path):
    pictures = draw_examples(TwoDetections(), OneCubeGenerator(), [1])
    assert len(pictures) == 1
    picture = pictures[0]
    assert picture.shape == (120, 160, 3) and picture.dtype == np.uint8
    # The true cube (green) spans u = 80 +- 500 * 25 / 475..525 = 56..106 px.
    assert _pixels_of(picture[:, 50:112], GT_COLOR, tolerance=30) > 50
    # One object, so only the best detection (shifted 30 mm = 30 px right) is drawn, in blue;
    # the weaker one (centred at u = 20 px) is not.
    assert _pixels_of(picture[:, 108:140], PRED_COLOR, tolerance=30) > 20
    assert _pixels_of(picture[:, :50], PRED_COLOR, tolerance=30) == 0
    assert draw_examples(TwoDetections(), OneCubeGenerator(), [0, 1], max_side=80)[1].shape == (60, 80, 3)


def test_evaluation_callback_writes_metrics_and_drawn_examples_to_tensorboard(tmp_path):
    import tensorflow as tf

    callback = EvaluateCallback(TwoDetections(), OneCubeGenerator(), tensorboard_dir=str(tmp_path),
                                tensorboard_images=3, verbose=0, symmetric_classes=[])
    logs = {}
    callback.on_epoch_end(4, logs)
    callback.on_train_end()
    found = {}
    for path in tmp_path.glob("events.out.tfevents.*"):
        for event in tf.compat.v1.train.summary_iterator(str(path)):
            for value in event.summary.value:
                found[value.tag] = (event.step, value.metadata.plugin_data.plugin_name, tf.make_ndarray(value.tensor))
    assert found["ADD(-S)"][:2] == (4, "scalars") and float(found["ADD(-S)"][2]) == logs["ADD(-S)"]
    # Both images (3 asked, 2 there), each [width, height, JPEG] with the cubes drawn.
    assert sorted(tag for tag, entry in found.items() if entry[1] == "images") == ["poses/0", "poses/1"]
    step, _, value = found["poses/1"]
    image = cv2.imdecode(np.frombuffer(value[2], np.uint8), cv2.IMREAD_COLOR)
    assert step == 4 and image.shape == (120, 160, 3) and (value[0], value[1]) == (b"160", b"120")
    assert _pixels_of(image[:, 50:112], GT_COLOR, tolerance=40) > 30
    with pytest.raises(ValueError, match="tensorboard_images must be an int >= 0"):
        EvaluateCallback(TwoDetections(), OneCubeGenerator(), tensorboard_images=-1)


def test_the_callback_draws_only_images_it_could_read(tmp_path):
    import tensorflow as tf

    class FirstDamaged(OneCubeGenerator):
        def load_image(self, index):
            if index == 0:
                raise OSError("Cannot read the image 0000.png (not an image file, or damaged)")
            return super().load_image(index)

    callback = EvaluateCallback(TwoDetections(), FirstDamaged(), tensorboard_dir=str(tmp_path),
                                tensorboard_images=3, verbose=0, symmetric_classes=[])
    with pytest.warns(UserWarning, match="skipped image 0"):
        callback.on_epoch_end(0, {})
    callback.on_train_end()
    tags = {value.tag for path in tmp_path.glob("events.out.tfevents.*")
            for event in tf.compat.v1.train.summary_iterator(str(path)) for value in event.summary.value}
    assert "poses/1" in tags and "poses/0" not in tags
    assert callback.last_result["settings"]["unreadable_images"].keys() == {"0"}
