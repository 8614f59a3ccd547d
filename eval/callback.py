"""A Keras callback that evaluates a prediction model during training.

Thin by design: it calls ``eval.evaluate.evaluate`` and copies the overall
metrics into the epoch logs (so ``ModelCheckpoint(monitor="ADD(-S)",
mode="max")`` and ``ReduceLROnPlateau`` can use them) and, optionally, into
TensorBoard, with a few images drawn with their true and predicted cubes.
"""

from __future__ import annotations

import math
import time

import cv2
import keras
import numpy as np
import tensorflow as tf
from tensorflow.core.framework import summary_pb2

from epose.core.outputs import EVALUATION_SCORE_THRESHOLD
from eval.evaluate import evaluate
from eval.plots import draw_examples
from eval.report import format_summary

# Longer side (pixels) of the images written to TensorBoard: enough to see a
# cube of a Linemod object. They are JPEG files (quality 90), far smaller than
# PNG files of photographs, so the event file of a long run stays small.
TENSORBOARD_IMAGE_SIDE = 480
TENSORBOARD_JPEG_QUALITY = 90


def _write_scalar(name, value, step):
    """A TensorBoard scalar, without the tensorboard package (tf.summary.scalar needs it).

    Writes the same event as tf.summary.scalar: a float32 tensor with the
    "scalars" plugin metadata.
    """
    metadata = summary_pb2.SummaryMetadata(
        plugin_data=summary_pb2.SummaryMetadata.PluginData(plugin_name="scalars"),
        data_class=summary_pb2.DATA_CLASS_SCALAR,
    )
    tf.summary.write(name, tf.constant(value, dtype=tf.float32), step=step, metadata=metadata)


def _write_image(name, image_bgr, step, description=""):
    """A TensorBoard image, without the tensorboard package (tf.summary.image needs it).

    Writes the event tf.summary.image writes for one image, the strings
    [width, height, encoded image] with the "images" plugin metadata, but
    JPEG-encoded (TensorBoard shows PNG and JPEG alike).
    """
    metadata = summary_pb2.SummaryMetadata(
        plugin_data=summary_pb2.SummaryMetadata.PluginData(plugin_name="images"),
        summary_description=description,
        data_class=summary_pb2.DATA_CLASS_BLOB_SEQUENCE,
    )
    ok, encoded = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, TENSORBOARD_JPEG_QUALITY])
    if not ok:
        raise ValueError(f"cannot encode the TensorBoard image {name!r} of shape {image_bgr.shape} as JPEG.")
    height, width = image_bgr.shape[:2]
    tensor = tf.constant([str(width).encode(), str(height).encode(), encoded.tobytes()], dtype=tf.string)
    tf.summary.write(name, tensor, step=step, metadata=metadata)


def _evaluated_indices(settings) -> list:
    """The image indices an evaluation scored: the first ones, without those it could not read."""
    unreadable = settings.get("unreadable_images") or {}
    return [i for i in range(settings["num_images"] + len(unreadable)) if str(i) not in unreadable]


class EvaluateCallback(keras.callbacks.Callback):
    """Runs ``evaluate`` every ``every`` epochs and logs every overall metric.

    Log keys (data units are those of the generator, mm for Linemod): "ADD",
    "ADD-S", "ADD(-S)", "5cm_5deg", "2D_projection", "mAP", "AUC_ADD-S",
    "AUC_ADD(-S)", "mean_translation_error", "std_translation_error",
    "mean_rotation_error", "std_rotation_error" (degrees), "mean_ADD_error",
    "std_ADD_error", "mean_ADD-S_error", ..., "mean_ADD(-S)_error",
    "std_ADD(-S)_error", "mean_projection_error" (pixels), "num_annotations",
    "num_detections", "num_matched". On epochs that are skipped the keys are
    absent (a monitoring callback then waits for the next evaluation).

    Args:
        prediction_model: the model of ``efficientpose.build_efficientpose``
            (evaluated through its ``prediction_view`` at the evaluation
            score threshold), or a Keras prediction model (the original's
            five outputs, optionally scalings, or a dict) whose own detection
            filter then applies; see ``eval.evaluate.evaluate``.
        generator: evaluation dataset with the original generator methods.
        every: int >= 1. Evaluate after epochs every, 2 * every, ... (1-based).
        tensorboard_dir: folder for tf.summary scalars, one per metric, at
            step = epoch, and the drawn images; None: no TensorBoard.
        tensorboard_images: int >= 0. Evaluation images written to
            TensorBoard after each evaluation (tags ``poses/<index>``, spread
            over the evaluated images) with their true (green) and predicted
            (blue) cubes (``eval.plots.draw_examples``); 0: none.
        prefix: str prepended to every log key (e.g. "val_"); "" by default.
        verbose: 0 silent, 1 prints a line before and the summary table after each evaluation.
        **evaluate_kwargs: passed to ``evaluate`` (score_threshold, by
            default ``EVALUATION_SCORE_THRESHOLD``; iou_threshold, save_path,
            report_path, plot_path, max_images, ...).
    """

    def __init__(self, prediction_model, generator, every=1, tensorboard_dir=None, prefix="",
                 verbose=1, tensorboard_images=0, **evaluate_kwargs):
        super().__init__()
        if not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be an int >= 1 (evaluate every k epochs), got {every!r}.")
        if not isinstance(tensorboard_images, int) or tensorboard_images < 0:
            raise ValueError(f"tensorboard_images must be an int >= 0 (images drawn per evaluation), "
                             f"got {tensorboard_images!r}.")
        if prediction_model is None or not callable(prediction_model):
            raise ValueError(
                "prediction_model must be the model of efficientpose.build_efficientpose or a Keras "
                "prediction model ([image, camera] -> boxes, scores, labels, rotations, "
                f"translations[, scalings]), not the training model; got {prediction_model!r}."
            )
        self.prediction_model = prediction_model
        self.generator = generator
        self.every = every
        self.tensorboard_dir = tensorboard_dir
        self.prefix = prefix
        self.verbose = verbose
        self.tensorboard_images = tensorboard_images
        self.evaluate_kwargs = evaluate_kwargs
        self.last_result = None
        self._writer = None

    def _summary_writer(self):
        if self._writer is None and self.tensorboard_dir is not None:
            self._writer = tf.summary.create_file_writer(str(self.tensorboard_dir))
        return self._writer

    def logged_values(self, result):
        """{log key: float} of an evaluate() result (NaN where undefined)."""
        values = {}
        for key, value in result["overall"].items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                values[f"{self.prefix}{key}"] = float(value)
        return values

    def on_epoch_end(self, epoch, logs=None):
        if (epoch + 1) % self.every != 0:
            return
        if self.verbose:
            print(f"\nEpoch {epoch + 1}: evaluating ...", flush=True)
        start = time.monotonic()
        result = evaluate(self.prediction_model, self.generator, **self.evaluate_kwargs)
        self.last_result = result
        values = self.logged_values(result)
        if logs is not None:
            logs.update(values)
        writer = self._summary_writer()
        if writer is not None:
            with writer.as_default():
                for key, value in values.items():
                    if math.isfinite(value):
                        _write_scalar(key, value, epoch)
                self._write_images(_evaluated_indices(result["settings"]), epoch)
            writer.flush()
        if self.verbose:
            count = result["settings"]["num_images"]
            print(f"Epoch {epoch + 1}: evaluation of {count} image{'' if count == 1 else 's'} in "
                  f"{time.monotonic() - start:.1f} s\n{format_summary(result)}")

    def _write_images(self, evaluated, epoch):
        """The first, last and evenly spaced of the ``evaluated`` image indices, drawn, as TensorBoard images."""
        count = min(self.tensorboard_images, len(evaluated))
        if count == 0:
            return
        indices = sorted({evaluated[int(round(i))] for i in np.linspace(0, len(evaluated) - 1, count)})
        threshold = self.evaluate_kwargs.get("score_threshold", EVALUATION_SCORE_THRESHOLD)
        pictures = draw_examples(self.prediction_model, self.generator, indices, score_threshold=threshold,
                                 max_side=TENSORBOARD_IMAGE_SIDE)
        for index, picture in zip(indices, pictures):
            _write_image(f"poses/{index}", picture, epoch,
                         description=f"evaluation image {index}: true cubes green, predicted cubes blue "
                                     f"(the best detections above score {threshold:g})")

    def on_train_end(self, logs=None):
        if self._writer is not None:
            self._writer.close()
            self._writer = None
