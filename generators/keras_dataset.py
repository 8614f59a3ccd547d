"""The Keras face of a generator: ``StepDataset(generator)`` is a ``keras.utils.PyDataset``.

The generators themselves import no TensorFlow, so that reading, checking and
evaluating a dataset never loads it; ``fit`` takes this wrapper:

    model.fit(StepDataset(train_generator), epochs=10)
"""

from __future__ import annotations

import keras


class StepDataset(keras.utils.PyDataset):
    """Training batches as one endless, seeded stream cut into epochs of ``steps`` batches.

    Keras epoch ``e``, batch ``i`` is global batch ``g = e * steps + i``:
    pass ``g // len(generator)`` over the data, batch ``g % len(generator)``
    of that pass (image order shuffled per pass, augmentation seeded per
    (pass, batch)). So ``--steps`` need not divide the data, no image
    repeats its augmentation within a pass, and a resumed run continues
    the stream exactly.

    Args:
        generator: ``generators.common.Generator`` (training split).
        steps: int or None. Batches per Keras epoch (None: one pass over the data).
        epoch: int. The Keras epoch the stream starts at (resume).
        workers, use_multiprocessing, max_queue_size: PyDataset options.
    """

    def __init__(self, generator, steps=None, epoch=0, workers=1, use_multiprocessing=False, max_queue_size=10):
        super().__init__(workers=workers, use_multiprocessing=use_multiprocessing, max_queue_size=max_queue_size)
        self.generator, self.epoch = generator, int(epoch)
        self.steps = len(generator) if steps is None else int(steps)
        self._orders = {}

    def __len__(self):
        return self.steps

    def _order(self, data_pass):
        order = self._orders.get(data_pass)
        if order is None:
            order = self.generator.epoch_order(data_pass)
            self._orders = {data_pass: order, **{k: v for k, v in self._orders.items() if k >= data_pass - 1}}
        return order

    def __getitem__(self, index):
        return self.batch(self.epoch * self.steps + int(index))

    def batch(self, step, part=0, parts=1):
        """Global batch ``step`` of the stream (counted from the stream's start, epoch 0), or the
        ``part``-th of its ``parts`` equal slices: one replica's share under a multi-worker
        strategy, whose workers each load only their own images.

        Returns ``(inputs, targets)``; each array's first axis is ``batch_size // parts``.
        """
        if self.generator.batch_size % parts:
            raise ValueError(f"a batch of {self.generator.batch_size} images does not cut into {parts} equal "
                             "slices: the batch size must be a multiple of the number of replicas")
        if not 0 <= part < parts:
            raise ValueError(f"part must be one of 0..{parts - 1}, got {part}")
        data_pass, batch = divmod(int(step), len(self.generator))
        group = self.generator.batch_group(self._order(data_pass), batch)
        size = len(group) // parts
        rng = self.generator.augmentation_rng(data_pass, batch, part=None if parts == 1 else part)
        inputs, targets = self.generator.compute_inputs_targets(group[part * size:(part + 1) * size], rng=rng)
        return tuple(inputs), targets

    def on_epoch_end(self):
        self.epoch += 1
