"""Where a training run computes: the tf.distribute strategy, the chief process, the dtype policy."""

from __future__ import annotations

import json
import os

import keras
import tensorflow as tf

STRATEGIES = ("none", "mirrored", "multi_worker")


def create_strategy(name):
    """The tf.distribute strategy of ``--strategy`` (one of ``STRATEGIES``; the default strategy for "none")."""
    if name == "mirrored":
        return tf.distribute.MirroredStrategy()
    if name == "multi_worker":
        return tf.distribute.MultiWorkerMirroredStrategy()
    if name == "none":
        return tf.distribute.get_strategy()
    raise ValueError(f"--strategy must be one of {STRATEGIES}, got {name!r}")


def is_chief() -> bool:
    """Whether this process writes the run folder: yes, except on non-chief multi-worker tasks (TF_CONFIG)."""
    tf_config = json.loads(os.environ.get("TF_CONFIG") or "{}")
    task = tf_config.get("task") or {}
    if task.get("type", "chief") == "chief":
        return True
    has_chief = "chief" in (tf_config.get("cluster") or {})
    return task.get("type") == "worker" and int(task.get("index", 0)) == 0 and not has_chief


def set_precision(enabled) -> str:
    """Sets the global Keras dtype policy (``mixed_float16`` or ``float32``); returns its name.

    float16 rather than bfloat16 also on CPU: the prediction model's NMS
    (tf.image.non_max_suppression) accepts float16 and float32 only. Keras
    wraps the optimizer in a LossScaleOptimizer. Meant for GPUs; on CPU it
    is slower than float32.
    """
    name = "mixed_float16" if enabled else "float32"
    keras.mixed_precision.set_global_policy(name)
    return name
