"""Training throughput and peak memory of EfficientPose phi 0, against the B0 line.

For each batch size a fresh subprocess (so that peak RSS is its own) builds
and compiles the model exactly as ``train.py`` does (Adam, clipnorm 0.001,
focal / smooth L1 / transformation losses, frozen BatchNorm, 512 px), takes
real batches from a small generated Linemod dataset (6DoF and colour
augmentation off: the step alone is timed) and measures, in the same process:

* one training step (``train_on_batch``, traced once, graph mode),
* one forward pass of the training model (inference mode, ``tf.function``),
* ``keras.applications.EfficientNetB0(weights=None)`` at 512 px, batch 1,
  inference mode: the B0 line of docs/BASELINES.md.

Each batch size runs in each of ``--precisions``: ``f32`` (float32) and
``bf16`` (``train.py --mixed-precision bf16``: mixed_bfloat16, losses and
outputs float32; a gain is expected only on CPUs with AMX: with AVX512-BF16 alone
a step measured slower than in float32), or ``fp16``.
The B0 line stays float32 in every process.

Reported: step ms, images/s, step / forward, step / B0 line and the peak RSS
(``ru_maxrss``) of the process. docs/BASELINES.md has the original on this
machine type: 600 ms a step at batch 1 (1.7 images/s, 7.7x the B0 line, peak
RSS 2.8 GB) and 1605 ms at batch 4 (2.5 images/s, 20.6x, 5.4 GB). Goal: at
least 1.2x the original's images/s, i.e. at most 7.7 / 1.2 = 6.4x the B0
line at batch 1 and 20.6 / 1.2 = 17.1x at batch 4, with no more memory; in
bf16 (issue 14) at least 2x at batch 4.

    python -m benchmarks.bench_train [--batch-sizes 1 4] [--precisions f32,bf16] [--runs 8] [--warmup 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

# The original EfficientPose on this machine type (docs/BASELINES.md): batch -> (B0 ratio, images/s, peak RSS GB).
ORIGINAL = {1: (7.7, 1.7, 2.8), 4: (1605 / 78, 2.5, 5.4)}
GOAL_SPEEDUP = {"f32": 1.2, "bf16": 2.0, "fp16": 1.2}
# The --mixed-precision value of each precision (None: float32).
PRECISIONS = {"f32": None, "bf16": "bf16", "fp16": "fp16"}


def measure(batch_size, data_dir, runs=8, warmup=2, image_size=None, precision="f32"):
    """Measures one batch size in one precision (``PRECISIONS``) in this process; returns a dict (seconds, bytes)."""
    import resource

    import keras
    import numpy as np
    import tensorflow as tf

    from benchmarks.timing import time_calls
    from epose.apps import training
    from epose.apps.training.distribute import set_precision
    from generators.keras_dataset import StepDataset

    argv = ["--phi", "0", "--batch-size", str(batch_size), "--seed", "0", "--no-6dof-augmentation",
            "--no-color-augmentation", "--workers", "0", "linemod", data_dir, "--object-id", "1"]
    if image_size:
        argv[:0] = ["--image-size", str(image_size)]
    args = training.parse_args(argv)
    generator = training.create_generators(args)["train"]
    policy = set_precision(PRECISIONS[precision])
    try:
        model = training.create_model(args, generator)
        training.compile_model(model, generator, args)
    finally:
        keras.mixed_precision.set_global_policy("float32")
    batches = [StepDataset(generator)[i] for i in range(min(len(generator), 3))]
    size = generator.image_size

    counter = {"i": 0}

    def step():
        inputs, targets = batches[counter["i"] % len(batches)]
        counter["i"] += 1
        model.training.train_on_batch(inputs, targets)

    forward_fn = tf.function(lambda image, camera: model.training([image, camera], training=False))
    inputs = batches[0][0]

    def forward():
        [o.numpy() for o in forward_fn(*inputs)]

    b0 = keras.applications.EfficientNetB0(weights=None, input_shape=(512, 512, 3))
    b0_fn = tf.function(lambda x: b0(x, training=False))
    b0_image = np.random.default_rng(0).standard_normal((1, 512, 512, 3)).astype(np.float32)

    def b0_line():
        b0_fn(b0_image).numpy()

    # The first step traces the training graph (about a minute on two cores); warm-up covers it.
    results = {
        "batch_size": batch_size,
        "precision": precision,
        "policy": policy,
        "image_size": size,
        "b0_line": time_calls(b0_line, runs=max(runs, 10), warmup=3),
        "forward": time_calls(forward, runs=runs, warmup=warmup),
        "step": time_calls(step, runs=runs, warmup=warmup),
    }
    results["b0_line_after"] = time_calls(b0_line, runs=max(runs, 10), warmup=1)
    results["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return results


def report(results):
    """Lines of the table of ``measure`` results (one per batch size)."""
    lines = [f"{'batch':>5} {'prec':>5} {'step ms':>9} {'images/s':>9} {'step/fwd':>9} {'step/B0':>8} {'B0 ms':>7} "
             f"{'RSS GB':>7}   original: step/B0  images/s  RSS GB   speedup vs original (by B0 ratio)"]
    for r in results:
        b, precision = r["batch_size"], r.get("precision", "f32")
        step, fwd = r["step"]["median"], r["forward"]["median"]
        b0 = min(r["b0_line"]["median"], r["b0_line_after"]["median"])
        ratio = step / b0
        original = ORIGINAL.get(b)
        orig = (f"{original[0]:17.1f} {original[1]:9.1f} {original[2]:7.1f}   {original[0] / ratio:5.2f}x "
                f"(goal {GOAL_SPEEDUP[precision]}x)" if original else "")
        lines.append(f"{b:>5} {precision:>5} {step * 1e3:9.1f} {b / step:9.2f} {step / fwd:9.2f} {ratio:8.2f} {b0 * 1e3:7.1f} "
                     f"{r['peak_rss_bytes'] / 1e9:7.2f}   {orig}")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--precisions", default="f32,bf16", help=f"comma-separated subset of {list(PRECISIONS)}")
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=None, help="input side (default 512, phi 0)")
    parser.add_argument("--json", help="also write the results here")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--data", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    precisions = [p for p in args.precisions.split(",") if p]
    if args.json and not args.worker:
        from epose.core.cli import check_output_file

        # Checked first: the workers take minutes, and a bad path found at the end would lose their figures.
        check_output_file(args.json, "--json", "train.json")
    unknown = sorted(set(precisions) - set(PRECISIONS))
    if unknown or not precisions:
        parser.error(f"--precisions: unknown {unknown}; choose from {list(PRECISIONS)}")

    if args.worker:  # one batch size and precision, in its own process
        result = measure(args.batch_sizes[0], args.data, args.runs, args.warmup, args.image_size, precisions[0])
        print("RESULT " + json.dumps(result))
        return 0

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sys.path.insert(0, root)
    from tests._linemod_fixture import make_linemod

    results = []
    with tempfile.TemporaryDirectory() as data:
        make_linemod(data, object_ids=(1,), num_images=8, seed=0)
        for batch, precision in ((b, p) for b in args.batch_sizes for p in precisions):
            command = [sys.executable, "-m", "benchmarks.bench_train", "--worker", "--data", data,
                       "--batch-sizes", str(batch), "--runs", str(args.runs), "--warmup", str(args.warmup),
                       "--precisions", precision]
            if args.image_size:
                command += ["--image-size", str(args.image_size)]
            env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
            done = subprocess.run(command, capture_output=True, text=True, cwd=root, env=env)
            lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
            if done.returncode or not lines:
                print(done.stdout[-2000:], done.stderr[-4000:], file=sys.stderr)
                return 1
            results.append(json.loads(lines[-1][len("RESULT "):]))
            print(f"batch {batch} {precision}: done", flush=True)
    print("\n".join(report(results)))
    if args.json:
        from epose.core.files import write_atomically

        write_atomically(args.json, json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
