"""A training run writes TensorBoard events to RUN/logs: losses, learning rate and images/s in
``train``, the evaluation metrics and drawn poses in ``evaluation``.

One tiny run (phi 0 at 128 px, eager, 1 epoch of 2 steps, as tests/apps/test_train.py keeps
them small; about half a minute on two cores, so marked slow) on a generated Linemod dataset;
its output is the quiet format (not a terminal). tests/evaluation/test_plots.py checks the
evaluation callback's images without a training run.
"""

import re

import cv2
import numpy as np
import pytest
import tensorflow as tf

from epose.apps import training
from tests._linemod_fixture import make_linemod

ARGV = ["--phi", "0", "--image-size", "128", "--workers", "0", "--seed", "0", "--run-eagerly",
        "--no-color-augmentation", "--epochs", "1", "--steps", "2"]
TRAIN_TAGS = {"epoch_loss", "epoch_classification_loss", "epoch_regression_loss", "epoch_transformation_loss",
              "epoch_learning_rate", "epoch_images_per_second"}
EVALUATION_TAGS = {"ADD", "ADD-S", "ADD(-S)", "5cm_5deg", "2D_projection", "mAP", "AUC_ADD-S", "AUC_ADD(-S)",
                   "num_annotations", "num_detections"}


def _events(folder):
    """{tag: [(step, plugin name, value)]} of the event files in ``folder``."""
    files = sorted(folder.glob("events.out.tfevents.*"))
    assert files, f"no event file in {folder}"
    found = {}
    for path in files:
        for event in tf.compat.v1.train.summary_iterator(str(path)):
            for value in event.summary.value:
                found.setdefault(value.tag, []).append(
                    (event.step, value.metadata.plugin_data.plugin_name, tf.make_ndarray(value.tensor)))
    return found


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("linemod")
    make_linemod(str(root), object_ids=(1,), num_images=6, seed=0)  # 5 training images, 1 held out
    return root, tmp_path_factory.mktemp("runs")


@pytest.mark.slow
def test_a_run_writes_scalars_and_drawn_poses_for_tensorboard(run, capsys):
    data, snapshots = run
    result = training.train(ARGV + ["--snapshot-path", str(snapshots), "linemod", str(data), "--object-id", "1"])
    assert result.exit_code == 0
    logs = result.run_dir / "logs"
    out = capsys.readouterr().out
    assert f"tensorboard --logdir {logs}" in out

    train = _events(logs / "train")
    assert TRAIN_TAGS <= set(train), sorted(train)
    for tag in TRAIN_TAGS:
        (step, plugin, value), = train[tag]
        assert step == 0 and plugin == "scalars" and np.isfinite(float(value)), tag
    assert float(train["epoch_learning_rate"][0][2]) == pytest.approx(1e-4)  # the original's Adam rate
    assert float(train["epoch_images_per_second"][0][2]) == pytest.approx(result.history["images_per_second"][0])
    assert not EVALUATION_TAGS & set(train)  # the metrics are written once, under evaluation

    evaluation = _events(logs / "evaluation")
    assert EVALUATION_TAGS <= set(evaluation), sorted(evaluation)
    (step, plugin, value), = evaluation["ADD(-S)"]
    assert step == 0 and plugin == "scalars" and float(value) == pytest.approx(result.history["ADD(-S)"][0])
    # The one held-out image, drawn: [width, height, encoded image] as tf.summary.image writes it.
    (step, plugin, value), = evaluation["poses/0"]
    assert step == 0 and plugin == "images"
    image = cv2.imdecode(np.frombuffer(value[2], np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (360, 480, 3)  # 640 x 480 shrunk to a longer side of 480
    assert (int(value[0]), int(value[1])) == (480, 360)
    assert image.std() > 5  # a picture, not a blank

    # The log is the quiet format: plain lines, images/s and the run's ETA.
    assert not re.search(r"\x1b\[|\r", out)
    assert re.search(r"Epoch 1/1 done in \d+:\d\d:\d\d .* \d+\.\d\d images/s  run ETA \d+:\d\d:\d\d", out), out
