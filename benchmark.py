"""Benchmarks of ePose for Keras 3; each prints medians and ratios to a baseline measured in the same run.

    python benchmark.py model        # prediction latency vs keras.applications.EfficientNetB0
    python benchmark.py runtime      # pre/post-processing and network in Keras, ONNX Runtime, TFLite
    python benchmark.py train        # training images/s and peak memory
    python benchmark.py generator    # data generator batches/s vs a training step
    python benchmark.py metrics      # ADD-S with a KD-tree vs brute force
    python benchmark.py synthetic    # synthetic renderer images/s
    python benchmark.py learning     # held-out ADD(-S) after a training budget, from scratch
    python benchmark.py precision    # held-out ADD(-S) of a trained model in OpenVINO f32, bf16, int8
    python benchmark.py gradients    # each loss term's gradient on the layers the heads share
    python benchmark.py probe        # the rotation a linear readout finds in those layers
    python benchmark.py headfit      # the rotation a fresh head learns from those layers, frozen
    python benchmark.py recalibration  # a trained model's held-out figures over re-estimated BatchNorm statistics

Each benchmark has its own options: ``python benchmark.py NAME -h``. Exit codes as every
script's (``epose.core.cli``): 0, 2 for bad input, 130 on Ctrl-C.
"""

import argparse
import importlib
import sys

from epose.apps.cli_contract import run_cli

BENCHMARKS = {
    "model": "benchmarks.bench_model",
    "runtime": "benchmarks.bench_runtime",
    "train": "benchmarks.bench_train",
    "generator": "benchmarks.bench_generator",
    "metrics": "benchmarks.bench_metrics",
    "synthetic": "benchmarks.bench_synthetic",
    "learning": "benchmarks.bench_learning",
    "precision": "benchmarks.bench_precision",
    "gradients": "benchmarks.bench_gradients",
    "probe": "benchmarks.bench_probe",
    "headfit": "benchmarks.bench_headfit",
    "recalibration": "benchmarks.bench_recalibration",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="benchmark.py", description=__doc__.split("\n\n")[0],
                                     epilog="\n".join(__doc__.split("\n\n")[1].splitlines()),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("benchmark", choices=BENCHMARKS, help="the benchmark to run (see below)")
    parser.add_argument("options", nargs=argparse.REMAINDER,
                        help="the benchmark's own options (python benchmark.py NAME -h)")
    return parser


def _main(argv) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    # Imported on use: each benchmark loads what it measures (TensorFlow, ONNX Runtime, ...).
    code = importlib.import_module(BENCHMARKS[args.benchmark]).main(args.options)
    return code if type(code) is int else 0  # a bool or a result dict is no exit code


def main(argv=None) -> int:
    """Runs one benchmark; returns the exit code (0, 2 bad input, 130 on Ctrl-C)."""
    return run_cli(_main, argv, prog="benchmark.py")


if __name__ == "__main__":
    sys.exit(main())
