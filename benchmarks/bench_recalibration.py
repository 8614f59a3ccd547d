"""How much a trained model's held-out figures depend on the BatchNorm statistics re-estimated before they are taken.

A model trained with BatchNorm (``--no-freeze-bn``) is evaluated with moving
statistics that ``BatchNormRecalibration`` re-estimates from zero over a few
training batches (``epose/apps/training/callbacks.py``). Their moving average
weighs the last batches most: at a momentum m, a batch k from the end weighs
m**k, so the estimate rests on about (1 + m) / (1 - m) batches whatever their
number (9 at the training callback's 0.8). For a train.py run (``--weights
RUN``), each setting (batches, momentum) re-estimates the statistics from the
batches of ``--repeats`` passes over the training data (other images and
augmentations each time, as at each epoch of a run) and evaluates the held-out
images after each, as the training's evaluation does (every detection down to a
score of 0.05): the spread of ADD(-S), ADD-S, mAP and the translation and
rotation errors over the repeats is the part of an evaluation's noise that the
statistics bring, with the weights fixed.

    python benchmark.py recalibration --weights RUN [--at best|last] [--setting 20 0.8 --setting 100 0.98]
        [--repeats 4] [--json recalibration.json]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from benchmarks.run_diagnostics import add_run_options, check_run, load_run, write_results

# (batches, momentum): the training callback's, and an estimate over about 100 batches.
DEFAULT_SETTINGS = ((20, 0.8), (100, 0.98))
# Figures of the overall report, averaged over the repeats.
FIGURES = ("ADD(-S)", "ADD-S", "mAP", "mean_translation_error", "mean_rotation_error")


def _parser():
    parser = argparse.ArgumentParser(prog="python benchmark.py recalibration", description=__doc__.split("\n\n")[0])
    add_run_options(parser, "recalibration.json")
    parser.add_argument("--setting", nargs=2, action="append", metavar=("BATCHES", "MOMENTUM"), default=None,
                        help="training batches of one re-estimation and the moving average's momentum; repeatable "
                             f"(default: {' and '.join(f'{b} {m:g}' for b, m in DEFAULT_SETTINGS)})")
    parser.add_argument("--repeats", type=int, default=4,
                        help="re-estimations per setting, each from another pass over the training data (4)")
    return parser


def settings_of(values) -> list:
    """[(batches, momentum)] from ``--setting`` pairs of strings; raises ``BadInput`` naming a bad one."""
    from epose.apps.runs import BadInput

    settings = []
    for batches, momentum in values:
        try:
            setting = (int(batches), float(momentum))
        except ValueError:
            raise BadInput(f"--setting {batches} {momentum}: give an integer number of batches and a momentum, "
                           "e.g. --setting 100 0.98") from None
        if setting[0] < 1 or not 0.0 <= setting[1] < 1.0:
            raise BadInput(f"--setting {batches} {momentum}: the batches must be >= 1 and the momentum in [0, 1)")
        settings.append(setting)
    return settings


def effective_batches(batches, momentum) -> float:
    """How many equally weighed batches a bias-corrected moving average over ``batches`` amounts to
    (Kish's effective sample size of the weights momentum**k, k = 0 .. batches - 1)."""
    weights = float(momentum) ** np.arange(int(batches))
    return float(weights.sum() ** 2 / (weights**2).sum())


def spread(rows) -> dict:
    """{figure: {"mean", "std", "min", "max"}} over the repeats' figures (NaN-free ones)."""
    summary = {}
    for figure in FIGURES:
        values = np.asarray([row[figure] for row in rows], np.float64)
        values = values[np.isfinite(values)]
        summary[figure] = ({"mean": float(values.mean()), "std": float(values.std()), "min": float(values.min()),
                            "max": float(values.max())} if values.size else None)
    return summary


def run(argv=None) -> dict:
    """The figures as a dict; raises ``BadInput`` for bad input."""
    from epose.apps.runs import BadInput
    from epose.core.cli import check_output_file

    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    settings = settings_of(args.setting) if args.setting else list(DEFAULT_SETTINGS)
    if args.repeats < 1:
        raise BadInput(f"--repeats must be >= 1, got {args.repeats}")
    if args.at == "init":
        raise BadInput("--at init: a model of random weights has no statistics worth re-estimating; "
                       "give --at best or --at last")
    check_run(args.weights)
    if args.json is not None:
        check_output_file(args.json, "--json", "recalibration.json")

    from epose.apps.training.callbacks import BatchNormRecalibration
    from epose.apps.training.run import create_generators
    from eval.evaluate import evaluate

    train_args, model = load_run(args.weights, args.at)
    if not train_args.no_freeze_bn:
        raise BadInput(f"--weights {args.weights} trained with frozen BatchNorm: its statistics are never "
                       "re-estimated (train with --no-freeze-bn)")
    generators = create_generators(train_args)
    results = {"weights": str(args.weights), "at": args.at, "repeats": args.repeats, "settings": []}
    for batches, momentum in settings:
        recalibration = BatchNormRecalibration(generators["train"], batches=batches, momentum=momentum,
                                               target=model.training)
        rows = []
        for data_pass in range(args.repeats):
            recalibration.on_epoch_end(data_pass)
            # The model itself, not its prediction graph (whose own filter keeps scores above 0.5 only): every
            # detection down to the evaluation's threshold, as in the training's evaluations.
            overall = evaluate(model, generators["validation"])["overall"]
            rows.append({figure: float(overall[figure]) for figure in FIGURES})
            print(f"{batches} batches, momentum {momentum:g}, pass {data_pass}: "
                  + ", ".join(f"{figure} {rows[-1][figure]:.3f}" for figure in FIGURES), flush=True)
        results["settings"].append({"batches": batches, "momentum": momentum,
                                    "effective_batches": effective_batches(batches, momentum),
                                    "repeats": rows, "spread": spread(rows)})
    results["json"] = args.json
    return results


def main(argv=None):
    """Prints the spread per setting and writes the JSON; returns 0 (bad input raises ``BadInput``: exit 2)."""
    results = run(argv)
    print(f"{results['weights']} ({results['at']}): {results['repeats']} re-estimations per setting")
    for setting in results["settings"]:
        print(f"{setting['batches']} batches at momentum {setting['momentum']:g} "
              f"(about {setting['effective_batches']:.0f} batches' weight):")
        for figure, values in setting["spread"].items():
            if values is not None:
                print(f"  {figure}: mean {values['mean']:.3f}, std {values['std']:.3f}, "
                      f"range {values['min']:.3f}-{values['max']:.3f}")
    write_results(results, results.pop("json"))
    return 0
