"""The callbacks of a training run: progress, NaN guard, evaluation, best and resume checkpoints, learning rate, logs.

The run folder they write (``epose.apps.runs`` has the format)::

    phi_0_linemod_best_ADD.h5         best weights by the monitored metric, in the
                                      original's legacy HDF5 layout (``efficientpose.weights``)
    history.csv                       one row of losses and metrics per epoch
    checkpoints/epoch-0003.weights.h5 last finished epoch: model and optimizer variables
    checkpoints/state.json            epoch, optimizer iterations, learning rate and the
                                      state of the best-checkpoint and learning-rate callbacks
    logs/train/                       TensorBoard: losses, learning rate, images/s per epoch
    logs/evaluation/                  TensorBoard: ADD(-S) and the other metrics, drawn poses

Every file is written to a temporary name and renamed, so an interrupted
run keeps its last good checkpoint and loses at most the epoch in progress.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import pathlib
import shlex
import signal
import sys
import tempfile
import threading
import time

import keras
import numpy as np
import tensorflow as tf

from efficientpose.weights import save_weights
from epose.apps.runs import CHECKPOINT_DIR, CONFIG_FILE, HISTORY_FILE, STATE_FILE, read_state
from epose.core.files import write_atomically
from eval.callback import EvaluateCallback
from generators.registry import dataset_entry

# Forward passes and momentum of the BatchNorm recalibration before each
# evaluation (0.8 ** 20: the statistics before it weigh about 1 %).
RECALIBRATION_BATCHES = 20
RECALIBRATION_MOMENTUM = 0.8
TENSORBOARD_DIR = "logs"
# Evaluation images drawn into TensorBoard after each evaluation.
TENSORBOARD_IMAGES = 3
# Progress lines per epoch when the output is not a terminal (a log file, a pipe).
QUIET_LINES_PER_EPOCH = 4
# ReduceLROnPlateau of the original (on the mean ADD(-S) distance).
PLATEAU = dict(factor=0.5, patience=25, min_delta=1e-4, cooldown=0, min_lr=1e-7)
# EvaluateCallback log key of the mean ADD(-S) distance (the original's
# "MixedAveragePointDistanceMean_in_mm").
MEAN_ADD_S_KEY = "mean_ADD(-S)_error"


class NaNLossError(RuntimeError):
    """Raised by ``NaNGuard`` when the training loss is no longer finite."""


def _finite(logs, key):
    """``logs[key]`` as a float, or None when it is absent or not finite."""
    value = (logs or {}).get(key)
    if value is None or not np.isfinite(float(value)):
        return None
    return float(value)


class NaNGuard(keras.callbacks.Callback):
    """Stops training (raises ``NaNLossError``) as soon as a batch loss is NaN or infinite.

    Raising, rather than setting ``stop_training``, skips the epoch's
    remaining callbacks, so no checkpoint of the broken weights is written.
    """

    def __init__(self):
        super().__init__()
        self.epoch = 0

    def on_epoch_begin(self, epoch, logs=None):
        self.epoch = epoch

    def on_train_batch_end(self, batch, logs=None):
        loss = (logs or {}).get("loss")
        if loss is not None and not np.isfinite(float(loss)):
            raise NaNLossError(f"the training loss became {float(loss)} at epoch {self.epoch + 1}, "
                               f"batch {batch + 1}")


class InterruptBetweenSteps(keras.callbacks.Callback):
    """Turns the first Ctrl-C of ``fit`` into a KeyboardInterrupt raised between two steps.

    Raised where the signal lands, a KeyboardInterrupt can interrupt
    TensorFlow's own Python code halfway (a data iterator's next element, a
    traced call) while its threads still work, and unwinding from there can
    end the process in native code instead of with exit 130. Here the first
    SIGINT only asks for the stop: it is raised at the end of the step in
    progress, or before the next epoch if it came during an epoch's end
    (evaluation, checkpoints), so that epoch's files are written first. A
    second Ctrl-C acts at once (the handler before is back).

    Use it as a context manager around ``fit`` (it takes SIGINT in the main
    thread only, and not where SIGINT is ignored) and pass it in ``callbacks``.
    """

    def __init__(self):
        super().__init__()
        self.requested = False
        self._previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            if previous not in (signal.SIG_IGN, None):  # None: a handler not set from Python, left alone
                self._previous = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def __exit__(self, *exc):
        self._restore()
        return False

    def _restore(self):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def _on_sigint(self, signum, frame):
        self.requested = True
        self._restore()
        print("Ctrl-C: stopping after this step (Ctrl-C again to stop at once) ...", file=sys.stderr, flush=True)

    def _stop_if_requested(self):
        if self.requested:
            raise KeyboardInterrupt

    def on_train_batch_end(self, batch, logs=None):
        self._stop_if_requested()

    def on_epoch_begin(self, epoch, logs=None):
        self._stop_if_requested()


def format_duration(seconds) -> str:
    """``H:MM:SS`` of a duration in seconds ("--:--:--" when unknown)."""
    if seconds is None or not math.isfinite(seconds):
        return "--:--:--"
    seconds = int(round(max(seconds, 0.0)))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _count(number, noun) -> str:
    return f"{number} {noun}" + ("" if number == 1 else "s")


class Progress(keras.callbacks.Callback):
    """What the run is doing: the first (tracing) step, losses, images/s and the ETA of the epoch and the run.

    It replaces Keras's progress bar (``fit(verbose=0)``). On a terminal the
    line of the current epoch is rewritten in place; otherwise (a log file,
    a pipe) it prints one line every ``every`` steps and one at each epoch's
    end, plain text without control characters. The first step of a process
    traces the training graph and takes far longer than the others: it is
    announced and timed on its own, and left out of images/s and the ETA.
    The time between one epoch's end and the next epoch (evaluation,
    checkpoints) counts in the run's ETA once it has been measured.

    At each epoch's end it adds ``images_per_second`` to the logs (training
    images per second of the epoch's timed steps, or of the whole epoch when
    its only step was the first one), for TensorBoard and history.csv: place
    it before the callbacks that write them.

    Args:
        epochs: int. The last epoch of the run (``--epochs``).
        steps: int >= 1. Steps per epoch.
        batch_size: int >= 1. Images per step (the global batch).
        every: int >= 1 or None. Steps between lines when not on a terminal;
            None: ``QUIET_LINES_PER_EPOCH`` lines per epoch.
        stream: text stream written to (default sys.stdout, looked up when used).
        interactive: bool or None. Rewrite one line per epoch in place; None:
            when the stream is a terminal.
        clock: () -> seconds, monotonic (``time.monotonic``).
        evaluated: bool. Epochs end with an evaluation; until the first one
            is timed, the run's ETA says it leaves them out.
    """

    def __init__(self, epochs, steps, batch_size, every=None, stream=None, interactive=None, clock=time.monotonic,
                 evaluated=True):
        super().__init__()
        if steps < 1 or batch_size < 1:
            raise ValueError(f"steps and batch_size must be >= 1, got steps={steps}, batch_size={batch_size}.")
        if every is not None and every < 1:
            raise ValueError(f"every must be >= 1 steps or None, got {every}.")
        self.epochs, self.steps, self.batch_size = int(epochs), int(steps), int(batch_size)
        self.every = int(every) if every is not None else max(1, math.ceil(self.steps / QUIET_LINES_PER_EPOCH))
        self._stream, self._interactive, self.clock, self.evaluated = stream, interactive, clock, bool(evaluated)
        self._epoch = self._epoch_start = self._epoch_end = None
        self._first_step_start = None
        self._traced = False
        self._timed_since, self._timed_steps = None, 0
        self._step_seconds = None  # mean of the last epoch with timed steps
        self._overhead = None  # seconds from an epoch's end to the next epoch's start
        self._width = 0

    @property
    def stream(self):
        return self._stream if self._stream is not None else sys.stdout

    @property
    def interactive(self) -> bool:
        if self._interactive is not None:
            return bool(self._interactive)
        isatty = getattr(self.stream, "isatty", None)
        return bool(isatty and isatty())

    # === Writing ===

    def _line(self, text, final=True):
        """Writes a line; on a terminal, a non-final line overwrites the current one."""
        if self.interactive:
            padding = " " * max(0, self._width - len(text))
            self._width = 0 if final else len(text)
            self.stream.write("\r" + text + padding + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def _break_line(self):
        """Ends a line being rewritten, so that other output starts on a line of its own."""
        if self._width:
            self.stream.write("\n")
            self._width = 0

    # === Rates ===

    def step_seconds(self):
        """Seconds per step: this epoch's timed steps, else the last epoch's; None before any."""
        if self._timed_steps:
            return (self.clock() - self._timed_since) / self._timed_steps
        return self._step_seconds

    def images_per_second(self):
        seconds = self.step_seconds()
        return self.batch_size / seconds if seconds else None

    def eta(self, step):
        """(seconds left in the epoch, seconds left in the run, whether the evaluations are included)."""
        seconds = self.step_seconds()
        if seconds is None:
            return None, None, False
        left_in_epoch = (self.steps - step) * seconds
        later_epochs = max(self.epochs - self._epoch - 1, 0)
        run = left_in_epoch + later_epochs * self.steps * seconds + (later_epochs + 1) * (self._overhead or 0.0)
        return left_in_epoch, run, self._overhead is not None

    def _status(self, step, logs, rate=None):
        losses = [f"loss {float(logs['loss']):.4g}"] if "loss" in (logs or {}) else []
        losses += [f"{key[:-len('_loss')]} {float(value):.4g}" for key, value in (logs or {}).items()
                   if key.endswith("_loss") and key != "loss" and not key.startswith("val_")]
        rate = rate or self.images_per_second()
        epoch_eta, run_eta, complete = self.eta(step)
        parts = [", ".join(losses), f"{rate:.2f} images/s" if rate else "-- images/s"]
        if step < self.steps:
            parts.append(f"epoch ETA {format_duration(epoch_eta)}")
        pending = self.evaluated and not complete and run_eta is not None
        parts.append(f"run ETA {format_duration(run_eta)}" + (" + evaluations" if pending else ""))
        return "  ".join(part for part in parts if part)

    # === Callback hooks ===

    def on_epoch_begin(self, epoch, logs=None):
        now = self.clock()
        if self._epoch is None:
            self._line(f"Training epochs {epoch + 1}-{self.epochs}: {_count(self.steps, 'step')} of "
                       f"{_count(self.batch_size, 'image')} each"
                       + ("" if self.interactive else f"; a progress line every {_count(self.every, 'step')}"))
        elif self._epoch_end is not None:
            self._overhead = now - self._epoch_end
        self._epoch, self._epoch_start = epoch, now
        self._timed_since, self._timed_steps = (now if self._traced else None), 0

    def on_train_batch_begin(self, batch, logs=None):
        if not self._traced and self._first_step_start is None:
            eager = bool(getattr(self.model, "run_eagerly", False))
            self._line("First step (run eagerly) ..." if eager else
                       "Tracing the training step: the first step builds the graph and takes much longer "
                       "than the others (a minute or more on a CPU) ...")
            self._first_step_start = self.clock()

    def on_train_batch_end(self, batch, logs=None):
        now, step = self.clock(), batch + 1
        if not self._traced:
            self._traced = True
            self._line(f"First step done in {now - self._first_step_start:.1f} s; the speed is measured "
                       "from the next step on.")
            self._timed_since, self._timed_steps = now, 0
        else:
            self._timed_steps += 1
        if step >= self.steps or self.step_seconds() is None:
            return  # the epoch's line follows, or no step has been timed yet
        if not self.interactive and step % self.every:
            return  # off a terminal only every N-th step has a line
        text = f"Epoch {self._epoch + 1}/{self.epochs} step {step}/{self.steps}  {self._status(step, logs)}"
        self._line(text, final=not self.interactive)

    def on_epoch_end(self, epoch, logs=None):
        now = self.clock()
        if self._timed_steps:
            self._step_seconds = (now - self._timed_since) / self._timed_steps
            rate = self.batch_size / self._step_seconds
        else:
            rate = self.steps * self.batch_size / max(now - self._epoch_start, 1e-9)
        if logs is not None:
            logs["images_per_second"] = rate
        self._line(f"Epoch {epoch + 1}/{self.epochs} done in {format_duration(now - self._epoch_start)}  "
                   f"{self._status(self.steps, logs, rate)}")
        self._timed_steps = 0
        self._epoch_end = now

    def on_train_end(self, logs=None):
        self._break_line()


class AveragedWeights(keras.callbacks.SwapEMAWeights):
    """Between epochs the model holds the moving average of its trained weights (``--ema``).

    The optimizer (``use_ema``) updates an exponential moving average of every
    trainable variable in each step. At the end of an epoch the average and
    the trained weights change places, so that the BatchNorm recalibration,
    the evaluation, the best checkpoint and the resume checkpoint all see the
    average (a resume file then holds the average in the model and the trained
    weights in the optimizer's slots); at the beginning of the next epoch they
    change back, and training goes on from the trained weights. When ``fit``
    ends, the model keeps the average, also when it stops before its last
    epoch (a budget, Ctrl-C), where ``fit``'s own finalisation would put the
    trained weights back.

    Must come before the BatchNorm recalibration in the callback list.

    Args:
        resumed: True when the run continues from a resume checkpoint of an
            ``--ema`` run (saved with the average in the model).
    """

    def __init__(self, resumed=False):
        super().__init__(swap_on_epoch=True)
        self._ema_weights_in_model = bool(resumed)
        self._averaged = None

    def on_epoch_end(self, epoch, logs=None):
        if self._averaged is None:
            print(f"The evaluation and the checkpoints take the moving average of the trained weights (--ema "
                  f"{float(self.model.optimizer.ema_momentum):g}); training goes on from the trained weights.",
                  flush=True)
        super().on_epoch_end(epoch, logs)
        self._averaged = [(variable, variable.numpy()) for variable in self.model.trainable_variables]

    def on_train_end(self, logs=None):
        if self._averaged is not None:
            for variable, value in self._averaged:
                variable.assign(value)


class BatchNormRecalibration(keras.callbacks.Callback):
    """Re-estimates the moving statistics of trained BatchNormalization layers before each evaluation.

    A BatchNormalization layer evaluates with moving averages of its batch
    statistics (momentum 0.99: the last ~100 steps). While the weights still
    change fast, as when training from random weights, those averages lag
    behind the network and inference sees other features than training:
    the scores then stay at the class prior and no detection passes the
    filter. At the end of each epoch this runs ``batches`` training batches
    forward in training mode (no gradient step) with a short momentum, so the
    averages describe the current weights; the evaluation and the best
    checkpoint then see them. The averages start from zero and are divided by
    ``1 - momentum ** batches`` at the end (as Adam corrects its moments): they
    are then the weighted mean of these batches' statistics alone, whatever the
    layer held before, and so the same in every worker of a multi-worker run,
    whose replicas each kept their own during the epoch.

    The statistics are those of the inputs the evaluated model sees: whole
    training images at the run's input size (``whole_image_inputs``), with
    ``--train-crop`` on that model (``target``), since windows that always
    hold the object have other feature statistics than a whole image. They
    are the first ``batches`` batches of the pass over the training data whose
    number is the epoch's, so every epoch sees other images and augmentations.

    Args:
        generator: the training generator (``len()`` and ``whole_image_inputs(index, data_pass)``; its
            batches are read, not consumed).
        batches: int >= 1. Forward passes per recalibration.
        momentum: float in [0, 1). Momentum of the moving averages during
            the recalibration (0.8: the last batches dominate).
        target: the model recalibrated; None: the fitted model.
    """

    def __init__(self, generator, batches=RECALIBRATION_BATCHES, momentum=RECALIBRATION_MOMENTUM, target=None):
        super().__init__()
        self.generator, self.batches, self.momentum = generator, int(batches), float(momentum)
        self.target = target
        self._forward = None

    @property
    def recalibrated(self):
        """The model whose statistics are re-estimated."""
        return self.model if self.target is None else self.target

    def _layers(self):
        return [layer for layer in self.recalibrated._flatten_layers()
                if isinstance(layer, keras.layers.BatchNormalization) and layer.trainable]

    def _batch(self, epoch, index):
        inputs = self.generator.whole_image_inputs(index % len(self.generator), data_pass=epoch)
        return tuple(np.asarray(x, np.float32) for x in inputs)

    def on_epoch_end(self, epoch, logs=None):
        layers = self._layers()
        if not layers:
            return
        if self._forward is None:
            model = self.recalibrated
            self._forward = tf.function(lambda image, camera: model([image, camera], training=True))
            print(f"Recalibrating the BatchNorm statistics over {self.batches} training batches before each "
                  "evaluation (the first time traces the forward pass) ...", flush=True)
        # The momentum is read when the function is traced (its first call);
        # training's own step was traced with the layers' momentum and keeps it.
        saved = [layer.momentum for layer in layers]
        for layer in layers:
            layer.momentum = self.momentum
            layer.moving_mean.assign(np.zeros(layer.moving_mean.shape, "float32"))
            layer.moving_variance.assign(np.zeros(layer.moving_variance.shape, "float32"))
        try:
            for index in range(self.batches):
                self._forward(*self._batch(epoch, index))
        finally:
            for layer, momentum in zip(layers, saved):
                layer.momentum = momentum
        correction = 1.0 / (1.0 - self.momentum ** self.batches)
        for layer in layers:
            layer.moving_mean.assign(layer.moving_mean * correction)
            layer.moving_variance.assign(layer.moving_variance * correction)


def copy_weights(source, target) -> None:
    """Sets every variable of ``target`` to ``source``'s: two models of one configuration, of any input size.

    The network is fully convolutional, so a model built for another input
    side has the same variables, in the same order and shapes (the anchors are
    constants, not variables). Raises ValueError when they differ.
    """
    source_weights, target_weights = source.weights, target.weights
    mismatched = [(a.path, tuple(a.shape), tuple(b.shape)) for a, b in zip(source_weights, target_weights)
                  if a.path != b.path or tuple(a.shape) != tuple(b.shape)]
    if len(source_weights) != len(target_weights) or mismatched:
        raise ValueError(f"copy_weights: {source.name} ({len(source_weights)} variables) and {target.name} "
                         f"({len(target_weights)}) are not one configuration; first differences: {mismatched[:3]}")
    target.set_weights(source.get_weights())


class CopyWeights(keras.callbacks.Callback):
    """At each epoch's end, copies every weight from ``source`` to ``target`` (``--train-crop``).

    ``fit`` trains a model at the window's input size; the evaluation and the
    best checkpoint are those of the model at the run's input size. One copy
    hands it the trained weights before its BatchNorm recalibration, a second
    one hands the recalibrated statistics back, so that the resume checkpoint
    of the fitted model holds them too.

    Args:
        target, source: models of one configuration; None: the fitted model.
    """

    def __init__(self, target=None, source=None):
        super().__init__()
        self.target, self.source = target, source

    def on_epoch_end(self, epoch, logs=None):
        copy_weights(self.model if self.source is None else self.source,
                     self.model if self.target is None else self.target)


class BestCheckpoint(keras.callbacks.Callback):
    """Saves the weights (legacy HDF5 layout, atomic) when ``monitor`` improves.

    Args:
        path: the .h5 file. monitor: log key. mode: "max" or "min".
        best: the best value so far (resume), or None.
        enabled: False: track the best value only (``--no-snapshots``, non-chief workers).
        saved_model: the model whose weights are written; None: the fitted model
            (another one with ``--train-crop``: the model at the run's input size).
    """

    def __init__(self, path, monitor, mode, best=None, enabled=True, saved_model=None):
        super().__init__()
        self.path, self.monitor, self.mode, self.best, self.enabled = str(path), monitor, mode, best, enabled
        self.saved_model = saved_model

    def on_epoch_end(self, epoch, logs=None):
        value = _finite(logs, self.monitor)
        if value is None:
            return
        # A tie goes to the later epoch: a metric that stays at 0 for the first
        # epochs must not keep the untrained weights of epoch 1 as the best.
        better = self.best is None or (value >= self.best if self.mode == "max" else value <= self.best)
        if not better:
            print(f"\nEpoch {epoch + 1}: {self.monitor} = {value:.4f}, best so far {self.best:.4f}")
            return
        previous, self.best = self.best, value
        if self.enabled:
            save_weights(self.model if self.saved_model is None else self.saved_model, self.path)
        if previous is not None and value == previous:
            what = f"ties the best {value:.4f} (the later epoch is kept)"
        else:
            what = "improved" + ("" if previous is None else f" from {previous:.4f}") + f" to {value:.4f}"
        print(f"\nEpoch {epoch + 1}: {self.monitor} {what}" + (f", saved {self.path}" if self.enabled else ""))


class HistoryCSV(keras.callbacks.CSVLogger):
    """``history.csv``: one row per epoch, one column per log key of the run.

    Keras's CSVLogger adds a ``val_`` column for every key when the first
    epoch's logs hold none, which, in a run without validation data, stay
    ``NA`` for ever. Here the columns are the keys the logs have; a resumed
    run appending to an existing file keeps that file's columns, so that its
    rows stay under their header.
    """

    def on_train_begin(self, logs=None):
        columns = _csv_columns(self.filename, self.sep) if self.append else None
        super().on_train_begin(logs)
        self.keys = columns

    def on_epoch_end(self, epoch, logs=None):
        if self.keys is None and logs:
            self.keys = sorted(logs)
        super().on_epoch_end(epoch, logs)


def _csv_columns(path, separator=","):
    """The columns (without ``epoch``) of the CSV file's header, or None if it has none."""
    try:
        with open(path, encoding="utf-8", newline="") as handle:
            header = next(csv.reader(handle, delimiter=separator), [])
    except FileNotFoundError:
        return None
    return [column for column in header if column != "epoch"] or None


class ResumableReduceLROnPlateau(keras.callbacks.ReduceLROnPlateau):
    """ReduceLROnPlateau whose counters can be restored after ``on_train_begin`` resets them."""

    def __init__(self, state=None, **kwargs):
        super().__init__(**kwargs)
        self.initial_state = state

    def on_train_begin(self, logs=None):
        super().on_train_begin(logs)
        if self.initial_state:
            self.wait = int(self.initial_state["wait"])
            self.cooldown_counter = int(self.initial_state["cooldown_counter"])
            if self.initial_state.get("best") is not None:
                self.best = float(self.initial_state["best"])

    def on_epoch_end(self, epoch, logs=None):
        if _finite(logs, self.monitor) is None:
            return  # not evaluated this epoch, or nothing detected yet: no plateau step
        super().on_epoch_end(epoch, logs)

    def state(self):
        best = None if self.best is None else float(self.best)
        return {"wait": int(self.wait), "cooldown_counter": int(self.cooldown_counter),
                "best": best if best is not None and np.isfinite(best) else None}


class ResumeCheckpoint(keras.callbacks.Callback):
    """After each epoch: model + optimizer variables and a JSON state, both atomic.

    Writes ``checkpoints/epoch-NNNN.weights.h5`` (Keras 3 format: every
    model and optimizer variable), then ``checkpoints/state.json`` naming
    it, then removes the previous epoch's file; so state.json always names
    a complete file. With ``config`` (a resumed run's new ``config.json``
    dict) it writes ``config.json`` once, at the first epoch's end, before
    state.json: a resume that fails before then leaves the old one.
    """

    def __init__(self, run_dir, best, plateau, write=True, config=None):
        super().__init__()
        self.folder = pathlib.Path(run_dir) / CHECKPOINT_DIR
        self.best, self.plateau, self.write, self.config = best, plateau, write, config

    def _save_weights(self, name):
        # Keras picks the format by the file name's ending, so the temporary name keeps it.
        fd, tmp = tempfile.mkstemp(prefix="tmp-", suffix=".weights.h5", dir=self.folder)
        os.close(fd)
        os.remove(tmp)
        try:
            self.model.save_weights(tmp)
            os.replace(tmp, self.folder / name)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    def on_epoch_end(self, epoch, logs=None):
        if not self.write:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        name = f"epoch-{epoch + 1:04d}.weights.h5"
        self._save_weights(name)
        if self.config is not None:
            write_atomically(self.folder.parent / CONFIG_FILE, json.dumps(self.config, indent=2, default=str))
            self.config = None
        previous = read_state(self.folder.parent)
        optimizer = self.model.optimizer
        state = {
            "epoch": epoch + 1,
            "weights": name,
            "iterations": int(optimizer.iterations.numpy()),
            "learning_rate": float(np.asarray(optimizer.learning_rate)),
            "best": {"monitor": self.best.monitor, "value": self.best.best},
            "plateau": self.plateau.state(),
            "logs": {k: float(v) for k, v in (logs or {}).items()
                     if isinstance(v, (int, float, np.floating)) and np.isfinite(float(v))},
            "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        write_atomically(self.folder / STATE_FILE, json.dumps(state, indent=2))
        if previous and previous.get("weights") != name:
            old = self.folder / previous["weights"]
            if old.exists():
                old.unlink()


def monitors(args, validation_generator) -> dict:
    """Metrics of the best checkpoint and of ReduceLROnPlateau, as the original chooses.

    One object (Linemod): ADD, or ADD-S for a symmetric object; several
    (Occlusion, the driving datasets): ADD(-S); the learning rate follows
    the mean ADD(-S) distance. Without evaluation both follow the
    (validation) loss.
    """
    if not args.evaluation:
        loss = "val_loss" if args.compute_val_loss else "loss"
        return {"best": loss, "best_mode": "min", "plateau": loss}
    if dataset_entry(args.dataset_type).single_object:
        object_id = validation_generator.class_labels_to_object_ids[0]
        best = "ADD-S" if validation_generator.is_symmetric_object(object_id) else "ADD"
    else:
        best = "ADD(-S)"
    return {"best": best, "best_mode": "max", "plateau": MEAN_ADD_S_KEY}


def _tensorboard_dir(args, run_dir, write_files):
    """The TensorBoard folder, or None (not asked for, not writing, or tensorboard not installed).

    Prints the command that opens it.
    """
    folder = str(run_dir / TENSORBOARD_DIR) if args.tensorboard_dir is None else args.tensorboard_dir
    if folder and importlib.util.find_spec("tensorboard") is None:
        print("TensorBoard logging is off: the 'tensorboard' package is not installed (pip install tensorboard); "
              f"losses and metrics are written to {run_dir / HISTORY_FILE}.")
        return None
    if not (folder and write_files):
        return None
    print(f"Watch the run in TensorBoard (losses, ADD(-S), drawn poses): tensorboard --logdir {shlex.quote(folder)}")
    return folder


def _evaluation(model, validation_generator, args, tensorboard_dir):
    save_path = args.validation_image_save_path
    entry = dataset_entry(args.dataset_type)
    if save_path and entry.single_object:
        save_path = os.path.join(save_path, entry.run_name(args))
    # The model itself, not its .prediction view: evaluation then sees every
    # detection down to the evaluation threshold, below the model's own filter.
    folder = None if tensorboard_dir is None else os.path.join(tensorboard_dir, "evaluation")
    return EvaluateCallback(model, validation_generator, every=1, verbose=1, save_path=save_path,
                            tensorboard_dir=folder, tensorboard_images=TENSORBOARD_IMAGES)


def create_callbacks(model, validation_generator, args, run_dir, config, state, write_files=True,
                     train_generator=None, write_config=False, trainer=None) -> list:
    """The training callbacks, in the order they must run at the end of an epoch.

    NaN guard -> progress (adds images_per_second to the logs) -> with ``--ema``
    the weights' moving average into the model -> TensorBoard
    (losses, learning rate, images/s in ``logs/train``) -> BatchNorm
    recalibration (trained BatchNorm only; with a ``trainer`` other than
    ``model``, ``--train-crop``: the fitted model's weights are copied to
    ``model``, which is recalibrated on the training generator's whole
    images and copied back) -> evaluation (adds ADD, ADD-S,
    ADD(-S), ... to the logs; writes them and drawn poses to
    ``logs/evaluation``) -> best checkpoint -> ReduceLROnPlateau -> history
    CSV -> resume checkpoint (which records the others' state; with
    ``write_config``, a resumed run's, it also writes ``config`` after the
    first finished epoch).
    """
    run_dir = pathlib.Path(run_dir)
    chosen = config["monitors"]
    tensorboard_dir = _tensorboard_dir(args, run_dir, write_files)
    progress = Progress(args.epochs, args.steps, args.batch_size, every=args.log_every, evaluated=args.evaluation)
    callbacks = [NaNGuard(), progress]
    if args.ema:
        callbacks.append(AveragedWeights(resumed=state is not None))
    # Before the evaluation, so that its metrics are written once, to logs/evaluation.
    if tensorboard_dir:
        callbacks.append(keras.callbacks.TensorBoard(log_dir=tensorboard_dir, histogram_freq=0, write_graph=False))
    windows = trainer is not None and trainer is not model
    if windows:
        callbacks.append(CopyWeights(target=model))
    if args.no_freeze_bn and train_generator is not None:
        if windows:
            callbacks += [BatchNormRecalibration(train_generator, target=model), CopyWeights(source=model)]
        else:
            callbacks.append(BatchNormRecalibration(train_generator))
    if args.evaluation:
        callbacks.append(_evaluation(model, validation_generator, args, tensorboard_dir))
    best_state = (state or {}).get("best") or {}
    best = BestCheckpoint(run_dir / config["files"]["best"], chosen["best"], chosen["best_mode"],
                          best=best_state.get("value"), enabled=args.snapshots and write_files, saved_model=model)
    plateau = ResumableReduceLROnPlateau(state=(state or {}).get("plateau"), monitor=chosen["plateau"],
                                         mode="min", verbose=1, **PLATEAU)
    # A schedule sets the rate itself; the plateau then only keeps its state for resume.
    callbacks += [best, plateau] if args.lr_schedule == "plateau" else [best]
    if write_files:
        callbacks.append(HistoryCSV(str(run_dir / HISTORY_FILE), append=state is not None))
    callbacks.append(ResumeCheckpoint(run_dir, best, plateau, write=write_files,
                                      config=config if write_config else None))
    return callbacks
