"""Benchmarks of ePose for Keras 3; each prints medians and ratios to a baseline measured in the same run.

    python benchmark.py model        # prediction latency vs keras.applications.EfficientNetB0
    python benchmark.py runtime      # pre/post-processing and network in Keras, ONNX Runtime, TFLite
    python benchmark.py train        # training images/s and peak memory
    python benchmark.py generator    # data generator batches/s vs a training step
    python benchmark.py metrics      # ADD-S with a KD-tree vs brute force
    python benchmark.py synthetic    # synthetic renderer images/s
    python benchmark.py learning     # held-out ADD(-S) after a training budget, from scratch
"""

import sys

BENCHMARKS = {
    "model": "benchmarks.bench_model",
    "runtime": "benchmarks.bench_runtime",
    "train": "benchmarks.bench_train",
    "generator": "benchmarks.bench_generator",
    "metrics": "benchmarks.bench_metrics",
    "synthetic": "benchmarks.bench_synthetic",
    "learning": "benchmarks.bench_learning",
}


def main(argv=None):
    import importlib

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in BENCHMARKS:
        print(f"usage: python benchmark.py {{{'|'.join(BENCHMARKS)}}} [options]", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHMARKS[argv[0]])
    module.main(argv[1:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
