"""Throughput of the training generator at phi 0, and its ratio to a training step.

Measures batches/s of ``LinemodGenerator`` with full augmentation (6DoF and
colour, as training uses it) at phi 0 (512 px): read in the main process, and
through Keras' PyDataset queue with ``--workers`` threads / processes. If
``efficientpose.build_efficientpose`` exists, also times one training step of
the phi-0 model on a generator batch and prints the ratio (goal >= 2: the
generator must outrun training).

    python benchmarks/bench_generator.py [--dataset PATH --object-id 1] [--batches 30] [--workers 2]

Without ``--dataset`` it writes a small 640x480 dataset of the Linemod layout
to a temporary folder (tests/_linemod_fixture.py).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from generators.keras_dataset import StepDataset  # noqa: E402


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", help="Linemod_preprocessed root (default: a generated one)")
    parser.add_argument("--object-id", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--batches", type=int, default=30, help="batches timed per setting")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-model", action="store_true", help="skip the training-step timing")
    parser.add_argument("--train-steps", type=int, default=5)
    return parser.parse_args(argv)


def make_generator(args, **kwargs):
    from generators.linemod import LinemodGenerator

    return LinemodGenerator(args.dataset, args.object_id, phi=0, batch_size=args.batch_size, seed=0,
                            use_6dof_augmentation=True, use_color_augmentation=True, **kwargs)


def time_direct(gen, batches):
    gen[0]  # warm-up
    start = time.perf_counter()
    for i in range(batches):
        gen[i % len(gen)]
    return batches / (time.perf_counter() - start)


def time_queue(gen, batches):
    """Batches/s through Keras' PyDataset adapter (the path ``fit`` uses)."""
    from keras.src.trainers.data_adapters.py_dataset_adapter import PyDatasetAdapter

    adapter = PyDatasetAdapter(gen, shuffle=False)
    iterator = iter(adapter.get_numpy_iterator())
    next(iterator)  # starts the workers
    start = time.perf_counter()
    count = 0
    while count < batches:
        try:
            next(iterator)
        except StopIteration:
            adapter.on_epoch_end()
            iterator = iter(adapter.get_numpy_iterator())
            continue
        count += 1
    rate = count / (time.perf_counter() - start)
    adapter.on_epoch_end()
    return rate


def time_training_step(gen, steps):
    import efficientpose

    build = getattr(efficientpose, "build_efficientpose", None)
    if build is None:
        return None
    import keras

    from efficientpose.losses import DEFAULT_LOSS_WEIGHTS, build_losses

    model = build(0, gen.num_classes())
    model.training.compile(optimizer=keras.optimizers.Adam(1e-4, clipnorm=0.001),
                           loss=build_losses(gen.get_all_3d_model_points_array_for_loss()),
                           loss_weights=DEFAULT_LOSS_WEIGHTS)
    inputs, targets = gen[0]
    model.training.train_on_batch(inputs, targets)  # compile / trace
    start = time.perf_counter()
    for _ in range(steps):
        model.training.train_on_batch(inputs, targets)
    return (time.perf_counter() - start) / steps


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.dataset is None:
        from tests import _linemod_fixture

        args.dataset = tempfile.mkdtemp(prefix="bench_generator_")
        _linemod_fixture.make_linemod(args.dataset, object_ids=(args.object_id,), num_images=80)
    results = {}
    results["main process"] = time_direct(make_generator(args), args.batches)
    results["queue, 1 worker thread"] = time_queue(StepDataset(make_generator(args)), args.batches)
    results[f"queue, {args.workers} threads"] = time_queue(
        StepDataset(make_generator(args), workers=args.workers), args.batches)
    results[f"queue, {args.workers} processes"] = time_queue(
        StepDataset(make_generator(args), workers=args.workers, use_multiprocessing=True), args.batches)
    print(f"Generator batches/s at phi 0 (512 px), batch {args.batch_size}, 6DoF + colour augmentation:")
    for name, rate in results.items():
        print(f"  {name:28s} {rate:7.2f} batches/s  ({1000 / rate:6.1f} ms/batch)")
    if not args.no_model:
        step = time_training_step(make_generator(args), args.train_steps)
        if step is None:
            print("efficientpose.build_efficientpose is absent: no training-step figure.")
        else:
            best = max(results.values())
            print(f"Training step, phi 0, batch {args.batch_size}: {1000 * step:.0f} ms "
                  f"({1 / step:.2f} steps/s)")
            print(f"Generator / training-step throughput: main process {results['main process'] * step:.1f}x, "
                  f"best {best * step:.1f}x (goal >= 2x)")
    return results


if __name__ == "__main__":
    main()
