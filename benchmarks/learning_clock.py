"""The learning benchmark's clock: a Keras callback, in a module of its own so that
``python benchmark.py learning -h`` answers without loading Keras."""

from __future__ import annotations

import math
import time

import keras


class Clock(keras.callbacks.Callback):
    """Training time (evaluation and the first, tracing step excluded), the budget stop and the curve:
    per evaluation [step, ADD(-S), training minutes, mean rotation error, mean translation error, mean size
    error, median volume ratio of the asymmetric objects, of the symmetric ones], the errors as logged (None
    where an evaluation matched nothing or the model predicts no size)."""

    def __init__(self, budget_s=math.inf, max_steps=None):
        super().__init__()
        self.budget_s, self.max_steps = budget_s, max_steps
        self.train_s, self.steps, self.step_s, self.curve = 0.0, 0, [], []

    def on_train_batch_begin(self, batch, logs=None):
        self.began = time.perf_counter()

    def on_train_batch_end(self, batch, logs=None):
        seconds = time.perf_counter() - self.began
        self.step_s.append(seconds)
        self.steps += 1
        # The first step traces the graph: compile time, not training time.
        self.train_s += seconds if self.steps > 1 else 0.0
        if self.train_s >= self.budget_s or (self.max_steps is not None and self.steps >= self.max_steps):
            self.model.stop_training = True

    def on_epoch_end(self, epoch, logs=None):
        if logs and "ADD(-S)" in logs:
            self.curve.append([self.steps, float(logs["ADD(-S)"]), round(self.train_s / 60.0, 2),
                               logs.get("mean_rotation_error"), logs.get("mean_translation_error"),
                               logs.get("mean_size_error_percent"), logs.get("median_volume_ratio_asymmetric"),
                               logs.get("median_volume_ratio_symmetric")])
        self.last_logs = dict(logs or {})
