"""Where a training run computes: the tf.distribute strategy, the chief process, the dtype policy."""

from __future__ import annotations

import json
import os

import keras
import tensorflow as tf

from epose.apps.training.cli import MIXED_PRECISION_CHOICES, PRECISION_POLICIES, STRATEGIES


class MultiWorkerMirroredStrategy(tf.distribute.MultiWorkerMirroredStrategy):
    """``tf.distribute.MultiWorkerMirroredStrategy`` whose ``reduce`` takes what Keras's ``fit`` gives it.

    Across several workers, TensorFlow's collective reduce takes one tensor at a time and
    reduces within a replica along ``axis``; Keras's ``fit`` gives it a whole distributed batch
    (a nest) before the first step, and the scalar logs of every step with ``axis=0``. Here
    the leaves of a nest are reduced one by one, in the same order on every worker, and a
    scalar (which has no axis) only across the replicas.
    """

    def reduce(self, reduce_op, value, axis=None):
        def reduce_leaf(leaf):
            local = self.experimental_local_results(leaf)[0]
            scalar = getattr(local, "shape", None) is not None and local.shape.rank == 0
            return super(MultiWorkerMirroredStrategy, self).reduce(reduce_op, leaf, None if scalar else axis)

        return tf.nest.map_structure(reduce_leaf, value)


def create_strategy(name):
    """The tf.distribute strategy of ``--strategy`` (one of ``STRATEGIES``; the default strategy for "none")."""
    if name == "mirrored":
        return tf.distribute.MirroredStrategy()
    if name == "multi_worker":
        return MultiWorkerMirroredStrategy()
    if name == "none":
        return tf.distribute.get_strategy()
    raise ValueError(f"--strategy must be one of {STRATEGIES}, got {name!r}")


def sharded_batches(strategy, stream, first_step=0):
    """The training stream of a multi-worker run, each worker loading only its replicas' images.

    Global batch ``g`` of ``stream`` (a ``generators.keras_dataset.StepDataset``
    whose generator's batch size is the global batch) is cut into one equal
    slice per replica of the whole cluster; a worker's input pipeline yields
    the slices of its own replicas, in replica order. Every worker walks the
    same seeded stream, so the replicas of one step see disjoint images and
    together the images of the batch a single process would train on (each
    slice drawing its own augmentation).

    Args:
        strategy: a ``tf.distribute`` strategy (``MultiWorkerMirroredStrategy``).
        stream: ``StepDataset``.
        first_step: the global batch the stream starts at (``initial_epoch * steps`` on resume).
    Returns:
        ``tf.distribute.DistributedDataset``, endless; ``fit`` takes it with ``steps_per_epoch``.
    """
    replicas = strategy.num_replicas_in_sync

    def pipeline(context):
        local = replicas // context.num_input_pipelines
        mine = [context.input_pipeline_id * local + k for k in range(local)]
        inputs, targets = stream.batch(first_step, mine[0], replicas)
        signature = tf.nest.map_structure(lambda array: tf.TensorSpec(array.shape, array.dtype),
                                          (inputs, targets))

        def slices():
            step = first_step
            while True:
                for replica in mine:
                    yield stream.batch(step, replica, replicas)
                step += 1

        return tf.data.Dataset.from_generator(slices, output_signature=signature).prefetch(len(mine))

    return strategy.distribute_datasets_from_function(pipeline)


def is_chief() -> bool:
    """Whether this process writes the run folder: yes, except on non-chief multi-worker tasks (TF_CONFIG)."""
    tf_config = json.loads(os.environ.get("TF_CONFIG") or "{}")
    task = tf_config.get("task") or {}
    if task.get("type", "chief") == "chief":
        return True
    has_chief = "chief" in (tf_config.get("cluster") or {})
    return task.get("type") == "worker" and int(task.get("index", 0)) == 0 and not has_chief


# /proc/cpuinfo flags of CPUs with bfloat16 matrix units (Intel AMX). AVX512-BF16's dot products
# alone do not count: oneDNN runs its bf16 convolutions there, yet a training step of phi 0 measured
# slower in mixed_bfloat16 than in float32 (docs/RESULTS.md, training speed).
BF16_CPU_FLAGS = ("amx_bf16",)

# What a bare --mixed-precision does on a CPU without them, and why.
NO_FAST_CPU_PRECISION = (
    "--mixed-precision: this CPU has no bfloat16 matrix units (AMX), where neither half type trains faster "
    "than float32 (measured in docs/RESULTS.md, training speed); training in float32. "
    "--mixed-precision bf16 or fp16 forces one.")


def cpu_has_bf16(cpuinfo=None) -> bool:
    """Whether the CPU has bfloat16 matrix units: an ``amx_bf16`` flag in ``cpuinfo`` (/proc/cpuinfo's text)."""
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
            mixed_float16 on a GPU, mixed_bfloat16 on a CPU with bfloat16 matrix
            units, otherwise float32 (``NO_FAST_CPU_PRECISION`` says why).
        has_gpu, has_bf16_cpu: bool or None (detected: TensorFlow's GPUs, ``cpu_has_bf16``).
    """
    if mode is None or mode is False:
        return "float32"
    if mode is True or mode == "auto":
        if has_gpu is None:
            has_gpu = bool(tf.config.list_physical_devices("GPU"))
        if has_gpu:
            return PRECISION_POLICIES["fp16"]
        return PRECISION_POLICIES["bf16"] if (cpu_has_bf16() if has_bf16_cpu is None else has_bf16_cpu) else "float32"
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
    if name == "float32" and mode not in (None, False):
        print(NO_FAST_CPU_PRECISION, flush=True)
    keras.mixed_precision.set_global_policy(name)
    return name
