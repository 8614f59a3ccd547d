"""Prediction latency of the phi-0 graphs against keras.applications.EfficientNetB0.

Batch 1, inference mode, the graphs compiled once with ``tf.function``;
the baseline is measured in the same run and every figure is also printed
as a ratio of medians to it. Goal (issue 2): EfficientPose phi 0 at most
1.6x the B0 line, the scale subnet adding at most 10 %.

    python benchmark.py model [--runs 15] [--phi 0]
"""

from __future__ import annotations

import argparse

import numpy as np


def _compiled(model):
    import tensorflow as tf

    return tf.function(lambda *inputs: model(list(inputs) if len(inputs) > 1 else inputs[0], training=False),
                       reduce_retracing=True)


def run(phi=0, runs=15, warmup=3):
    """Measures the graphs; returns dict name -> timing stats (seconds)."""
    import keras

    import efficientpose as ep
    from benchmarks.timing import time_interleaved

    size = ep.PHI_TABLE[phi]["input_size"]
    rng = np.random.default_rng(0)
    image = rng.standard_normal((1, size, size, 3)).astype(np.float32)
    camera = np.array([[572.4, 573.6, 325.3, 242.0, 1000.0, size / 640]], np.float32)

    b0 = keras.applications.EfficientNetB0(weights=None, input_shape=(size, size, 3))
    baseline = _compiled(b0)
    calls = {"keras.applications.EfficientNetB0 (baseline)": lambda: baseline(image).numpy()}
    variants = {
        f"EfficientPose phi {phi} prediction": dict(),
        f"ePose phi {phi} prediction (BN, scale subnet)": dict(scale_subnet=True, norm="batch"),
        f"EfficientPose phi {phi} + scale subnet (GN)": dict(scale_subnet=True),
    }
    for name, kwargs in variants.items():
        call = _compiled(ep.build_efficientpose(phi, 1, **kwargs).prediction)
        calls[name] = lambda call=call: [o.numpy() for o in call(image, camera)]
    # One call of each graph per round: every graph sees the same load of a shared machine.
    results = time_interleaved(calls, runs, warmup)
    return results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--phi", type=int, default=0)
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--warmup", type=int, default=3)
    args = parser.parse_args(argv)
    from benchmarks.timing import format_row

    results = run(args.phi, args.runs, args.warmup)
    names = list(results)
    baseline = results[names[0]]
    for name in names:
        print(format_row(name, results[name], None if name == names[0] else baseline))
    plain = results[names[1]]
    for name in names[2:]:
        print(f"{name}: {results[name]['median'] / plain['median']:.3f}x the plain EfficientPose")
    return results


if __name__ == "__main__":
    main()
