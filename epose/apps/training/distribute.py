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


# ``--mixed-precision`` values and the Keras dtype policy each one sets.
PRECISION_POLICIES = {"bf16": "mixed_bfloat16", "fp16": "mixed_float16"}
MIXED_PRECISION_CHOICES = ("auto", *PRECISION_POLICIES)
# /proc/cpuinfo flags of CPUs with bfloat16 matrix units (Intel AMX) or dot products (AVX512-BF16).
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


def explicit_mixed_precision(argv):
    """``argv`` (list of str) with a bare ``--mixed-precision`` written ``--mixed-precision=auto``.

    The flag takes an optional value; argparse would otherwise take the
    dataset subcommand that follows a bare flag (``--mixed-precision linemod
    PATH``) for its value.
    """
    return ["--mixed-precision=auto" if item == "--mixed-precision" and
            (k + 1 == len(argv) or argv[k + 1] not in MIXED_PRECISION_CHOICES) else item
            for k, item in enumerate(argv)]


def cpu_has_bf16(cpuinfo=None) -> bool:
    """Whether the CPU has bfloat16 units: an ``amx_bf16`` or ``avx512_bf16`` flag in ``cpuinfo`` (/proc/cpuinfo's text)."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo", encoding="utf-8") as handle:
                cpuinfo = handle.read()
        except OSError:
            return False
    flags = set(cpuinfo.split())
    return any(flag in flags for flag in BF16_CPU_FLAGS)


def precision_policy(mode, has_gpu=None, has_bf16_cpu=None) -> str:
    """The Keras dtype policy of ``--mixed-precision``.

    Args:
        mode: None or False (float32); ``"bf16"`` (mixed_bfloat16); ``"fp16"``
            (mixed_float16); ``"auto"`` or True (a bare ``--mixed-precision``):
            mixed_float16 on a GPU, mixed_bfloat16 on a CPU with bfloat16 units,
            otherwise mixed_float16 as the flag always meant.
        has_gpu, has_bf16_cpu: bool or None (detected: TensorFlow's GPUs, ``cpu_has_bf16``).
    """
    if mode is None or mode is False:
        return "float32"
    if mode is True or mode == "auto":
        if has_gpu is None:
            has_gpu = bool(tf.config.list_physical_devices("GPU"))
        if has_gpu:
            return PRECISION_POLICIES["fp16"]
        return PRECISION_POLICIES["bf16" if (cpu_has_bf16() if has_bf16_cpu is None else has_bf16_cpu) else "fp16"]
    if mode not in PRECISION_POLICIES:
        raise ValueError(f"--mixed-precision must be one of {MIXED_PRECISION_CHOICES}, got {mode!r}")
    return PRECISION_POLICIES[mode]


def set_precision(mode) -> str:
    """Sets the global Keras dtype policy of ``--mixed-precision`` (``precision_policy``); returns its name.

    The model's losses and outputs stay float32 under either policy: the
    layers after the heads, the detection filter (whose
    tf.image.non_max_suppression takes float16 and float32 only) included,
    are built with dtype float32 (efficientpose.model). Under mixed_float16
    Keras wraps the optimizer in a LossScaleOptimizer; bfloat16 has float32's
    exponent range and needs no loss scaling.
    """
    name = precision_policy(mode)
    keras.mixed_precision.set_global_policy(name)
    return name
