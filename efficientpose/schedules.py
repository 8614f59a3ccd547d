"""Learning-rate schedules for training from scratch.

The original trains from ImageNet weights with a constant rate that
ReduceLROnPlateau lowers. From random weights a large constant rate diverges
early and a small one barely moves in a CPU-sized budget; a linear warm-up to
a large peak followed by a cosine decay trains fast and ends settled.
"""

from __future__ import annotations

import math

import keras
from keras import ops


@keras.saving.register_keras_serializable(package="efficientpose")
class WarmupCosine(keras.optimizers.schedules.LearningRateSchedule):
    """Linear warm-up from 0 to ``peak`` over ``warmup_steps``, then cosine decay to ``peak * final_fraction``.

    Args:
        peak: float > 0. Learning rate at the end of the warm-up.
        total_steps: int >= 1. Optimizer steps of the whole run; the rate
            stays at its final value after them.
        warmup_steps: int in [0, total_steps]. Steps of the linear warm-up.
        final_fraction: float in [0, 1]. Final rate relative to ``peak``.
    """

    def __init__(self, peak, total_steps, warmup_steps=0, final_fraction=0.0):
        if not (isinstance(peak, (int, float)) and peak > 0 and math.isfinite(peak)):
            raise ValueError(f"peak must be a finite learning rate > 0, got {peak!r}.")
        if not (isinstance(total_steps, int) and total_steps >= 1):
            raise ValueError(f"total_steps must be an integer >= 1 (epochs x steps per epoch), got {total_steps!r}.")
        if not (isinstance(warmup_steps, int) and 0 <= warmup_steps <= total_steps):
            raise ValueError(f"warmup_steps must be an integer in [0, total_steps={total_steps}], got {warmup_steps!r}.")
        if not 0.0 <= final_fraction <= 1.0:
            raise ValueError(f"final_fraction must be in [0, 1], got {final_fraction!r}.")
        self.peak = float(peak)
        self.total_steps = total_steps
        self.warmup_steps = warmup_steps
        self.final_fraction = float(final_fraction)

    def __call__(self, step):
        step = ops.cast(step, "float32")
        warm = ops.cast(max(self.warmup_steps, 1), "float32")
        decay_steps = ops.cast(max(self.total_steps - self.warmup_steps, 1), "float32")
        progress = ops.clip((step - self.warmup_steps) / decay_steps, 0.0, 1.0)
        cosine = self.final_fraction + (1.0 - self.final_fraction) * 0.5 * (1.0 + ops.cos(math.pi * progress))
        warmup = (step + 1.0) / warm
        return self.peak * ops.where(step < self.warmup_steps, warmup, cosine)

    def get_config(self):
        return {"peak": self.peak, "total_steps": self.total_steps, "warmup_steps": self.warmup_steps,
                "final_fraction": self.final_fraction}
