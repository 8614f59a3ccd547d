"""A Keras callback that evaluates a prediction model during training.

Thin by design: it calls ``eval.evaluate.evaluate`` and copies the overall
metrics into the epoch logs (so ``ModelCheckpoint(monitor="ADD(-S)",
mode="max")`` and ``ReduceLROnPlateau`` can use them) and, optionally, into
TensorBoard.
"""

from __future__ import annotations

import math

import keras
import tensorflow as tf
from tensorflow.core.framework import summary_pb2

from eval.evaluate import evaluate
from eval.report import format_summary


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
            step = epoch; None: no TensorBoard.
        prefix: str prepended to every log key (e.g. "val_"); "" by default.
        verbose: 0 silent, 1 prints the summary table after each evaluation.
        **evaluate_kwargs: passed to ``evaluate`` (score_threshold, by
            default ``EVALUATION_SCORE_THRESHOLD``; iou_threshold, save_path,
            report_path, plot_path, max_images, ...).
    """

    def __init__(self, prediction_model, generator, every=1, tensorboard_dir=None, prefix="",
                 verbose=1, **evaluate_kwargs):
        super().__init__()
        if not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be an int >= 1 (evaluate every k epochs), got {every!r}.")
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
            writer.flush()
        if self.verbose:
            print(f"\nEpoch {epoch + 1}: evaluation\n{format_summary(result)}")

    def on_train_end(self, logs=None):
        if self._writer is not None:
            self._writer.close()
            self._writer = None
